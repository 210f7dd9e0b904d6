"""Figures (matplotlib, Agg backend: files only, no display needed)."""

import matplotlib

matplotlib.use("Agg")  # before any module here imports pyplot

from .sweep import SCATTER_POINTS as SCATTER_POINTS  # noqa: E402
from .sweep import before_after as before_after  # noqa: E402
from .sweep import breakaway as breakaway  # noqa: E402
from .sweep import convergence as convergence  # noqa: E402
from .sweep import curves as curves  # noqa: E402
from .sweep import design_convergence as design_convergence  # noqa: E402
from .sweep import end_to_end as end_to_end  # noqa: E402
from .sweep import frictional_lag as frictional_lag  # noqa: E402
from .sweep import gate_comparison as gate_comparison  # noqa: E402
from .sweep import member_title as member_title  # noqa: E402
from .sweep import metric_figure as metric_figure  # noqa: E402
from .sweep import overlaid_distributions as overlaid_distributions  # noqa: E402
from .sweep import presliding as presliding  # noqa: E402
from .sweep import sobol_bars as sobol_bars  # noqa: E402
from .sweep import spec_histogram as spec_histogram  # noqa: E402
from .sweep import stick_slip as stick_slip  # noqa: E402
from .sweep import sweep_figure as sweep_figure  # noqa: E402
from .sweep import tornado as tornado  # noqa: E402
from .sweep import trajectory as trajectory  # noqa: E402
from .sweep import work_precision as work_precision  # noqa: E402
