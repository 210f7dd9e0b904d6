"""Figures (matplotlib, Agg backend: files only, no display needed).

Its modules: `figure` (what every figure shares: panels, finish, the file), `members`
(single solves), `sweep` (a sweep's table and its report), `design` (the design studies),
`bench` (the bench's results), `classic` (the classic LuGre experiments).
"""

import matplotlib

matplotlib.use("Agg")  # before any module here imports pyplot

from .bench import end_to_end as end_to_end  # noqa: E402
from .bench import work_precision as work_precision  # noqa: E402
from .classic import breakaway as breakaway  # noqa: E402
from .classic import frictional_lag as frictional_lag  # noqa: E402
from .classic import presliding as presliding  # noqa: E402
from .classic import stick_slip as stick_slip  # noqa: E402
from .design import before_after as before_after  # noqa: E402
from .design import design_convergence as design_convergence  # noqa: E402
from .design import gate_comparison as gate_comparison  # noqa: E402
from .members import curves as curves  # noqa: E402
from .members import member_title as member_title  # noqa: E402
from .members import trajectory as trajectory  # noqa: E402
from .sweep import SCATTER_POINTS as SCATTER_POINTS  # noqa: E402
from .sweep import convergence as convergence  # noqa: E402
from .sweep import metric_figure as metric_figure  # noqa: E402
from .sweep import overlaid_distributions as overlaid_distributions  # noqa: E402
from .sweep import sobol_bars as sobol_bars  # noqa: E402
from .sweep import spec_histogram as spec_histogram  # noqa: E402
from .sweep import sweep_figure as sweep_figure  # noqa: E402
from .sweep import tornado as tornado  # noqa: E402
