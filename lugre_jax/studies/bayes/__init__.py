"""Bayesian calibration (`kind = "bayes"`): the posterior of model parameters given
measurements, by NUTS through the solver.

Its modules, each importing only those above it here: `config` (the TOML read and
checked), `transforms` (the sampler's unconstrained space, the priors' densities),
`model` (the solves and the log-density), `sampler` (starts, mass matrix, NUTS),
`chains` (in this process or on several), `plots` and `report` (ArviZ output, figures,
the text), `study` (a run, end to end).

Output in DIR: `design.json`, `posterior.nc` (ArviZ InferenceData: posterior,
sample_stats, observed_data) and `report/` (report.md, posterior.csv, trace.png,
pair.png, predictive.png).
"""

from .chains import sample as sample
from .config import PAPER_GATES as PAPER_GATES
from .config import PAPER_TIMES as PAPER_TIMES
from .config import BayesConfig as BayesConfig
from .config import Observations as Observations
from .config import Prior as Prior
from .config import load as load
from .model import Solves as Solves
from .model import log_density as log_density
from .model import predictor as predictor
from .report import R_HAT_LIMIT as R_HAT_LIMIT
from .report import arviz as arviz
from .report import convergence_problems as convergence_problems
from .report import inference_data as inference_data
from .report import predictive as predictive
from .report import summarize as summarize
from .sampler import initial_positions as initial_positions
from .sampler import sample_chains as sample_chains
from .study import run as run
from .transforms import draws_by_name as draws_by_name
from .transforms import log_halfnormal_v as log_halfnormal_v
from .transforms import to_theta as to_theta
