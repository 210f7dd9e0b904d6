"""Design under uncertainty (`kind = "robust"`): design variables chosen so that the
cylinder meets its spec for the members it will really see (`study`: the method)."""

from .study import Constraint as Constraint
from .study import Objective as Objective
from .study import Problem as Problem
from .study import RobustConfig as RobustConfig
from .study import Sample as Sample
from .study import Variable as Variable
from .study import estimate as estimate
from .study import load as load
from .study import members_needed as members_needed
from .study import optimise as optimise
from .study import run as run
from .study import smooth_probability as smooth_probability
from .study import spec_of as spec_of
from .study import statistic as statistic
