"""Bayesian calibration (`kind = "bayes"`): the posterior of model parameters given
measurements, by NUTS through the solver (`model`), its chains on processes (`chains`)
and its figures (`plots`)."""

from .model import PAPER_GATES as PAPER_GATES
from .model import PAPER_TIMES as PAPER_TIMES
from .model import R_HAT_LIMIT as R_HAT_LIMIT
from .model import BayesConfig as BayesConfig
from .model import Solves as Solves
from .model import _arviz as _arviz
from .model import convergence_problems as convergence_problems
from .model import draws_by_name as draws_by_name
from .model import inference_data as inference_data
from .model import initial_positions as initial_positions
from .model import load as load
from .model import log_density as log_density
from .model import log_halfnormal_v as log_halfnormal_v
from .model import predictor as predictor
from .model import run as run
from .model import sample as sample
from .model import summarize as summarize
from .model import to_theta as to_theta
