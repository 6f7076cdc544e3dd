"""Keep the terminal for quietframe's own output: Ax, BoTorch and GPyTorch talk a lot."""

from __future__ import annotations

import logging
import sys
import warnings


def quiet_libraries(load_ax: bool) -> None:
    """Ax logs every trial at INFO and BoTorch warns about routine numerics; the campaign's
    own progress and ledger say what matters, so keep the terminal for those."""
    if load_ax:  # Ax logs at INFO while it imports, before its levels can be set
        logging.disable(logging.INFO)
        try:
            import ax  # noqa: F401
        finally:
            logging.disable(logging.NOTSET)
    logging.getLogger("ax").setLevel(logging.WARNING)
    # quietframe's own warnings (e.g. a refused candidate) reach people as the one-line error
    # or the ledger row; no second copy on stderr.
    logging.getLogger("quietframe").addHandler(logging.NullHandler())
    for module in ("ax", "botorch", "gpytorch", "linear_operator"):
        warnings.filterwarnings("ignore", module=module)
    if "ax" in sys.modules:
        from ax.utils.common.logger import set_ax_logger_levels

        set_ax_logger_levels(logging.WARNING)
