"""Design under uncertainty: choose design variables (the throttle C, the volume V0, any
parameter) so that the cylinder meets its spec for the members it will really see.

Sample-average approximation: a fixed set of common random members (the `[params]`
distributions and `[correlation]` of a sweep, `members` of them) is solved at every
iterate as one batched sweep, with the forward-mode sensitivities of every member's
metrics to the design variables (the sweep engine's workers: the same compiled solve at
every iterate). Fixed members make the objective a deterministic, almost everywhere
smooth function of the design, which SciPy's SLSQP optimises on the design variables
scaled to [0, 1] (log-scaled where the bounds are positive), with exact gradients:

- statistics: the mean, the sd, mean + 2·sd, and quantiles by the Harrell-Davis estimator
  (a Beta-weighted sum of every order statistic: continuous in the design, with a
  gradient that barely jumps where two members swap ranks, where the sample quantile's
  jumps from one member to the next);
- a chance constraint P(low ≤ y ≤ high) ≥ p by a smoothed indicator: each member counts
  σ((y − low)/τ)·σ((high − y)/τ), σ the logistic function and τ = `smoothing` × the sd of
  y at the start: its gradient is nonzero where members are near the limits, where the
  exact indicator's is zero almost everywhere. A member without a value counts as outside.

After the optimiser stops, `validation_members` new members (another seed) are solved at
the chosen design: the objective and each constraint's probability out of sample, with
95 % intervals (`uq.summary`).

Its modules, each importing only those above it here: `config` (the TOML read and
checked), `statistics` (the statistics and their gradients), `sample` (the common
members and their solves), `problem` (the SAA objective and constraints), `optimiser`
(SLSQP), `report` (design.json's result, the text and figures), `study` (a run, end to
end).
"""

from .config import Constraint as Constraint
from .config import Objective as Objective
from .config import RobustConfig as RobustConfig
from .config import Variable as Variable
from .config import load as load
from .optimiser import optimise as optimise
from .problem import Problem as Problem
from .report import members_needed as members_needed
from .sample import Sample as Sample
from .sample import spec_of as spec_of
from .statistics import estimate as estimate
from .statistics import smooth_probability as smooth_probability
from .statistics import statistic as statistic
from .study import run as run
