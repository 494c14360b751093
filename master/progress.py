"""A progress bar with ETA over simulated time (tqdm), as an observer of the driver.

The bar counts simulated seconds from start to stop, so its ETA holds for adaptive steps too; the postfix
shows the current macro-step, the iterations of the last step and the rejected attempts so far. It writes to
stderr and is off with ``--quiet`` (or when ``enabled`` is False).
"""

from __future__ import annotations

import sys

from tqdm import tqdm


class ProgressBar:
    """Observer that advances a tqdm bar by each accepted step's H.

    Parameters
    ----------
    t_start, t_stop : float — the experiment's span [s]
    enabled : bool — False: do nothing (scripts, --quiet)
    label : str — text in front of the bar
    """

    def __init__(self, t_start: float, t_stop: float, enabled: bool = True, label: str = "rebcosim"):
        self.t_start, self.t_stop = float(t_start), float(t_stop)
        self.enabled = enabled
        self.label = label
        self.bar = None
        self.rejected = 0

    def on_start(self, sim) -> None:
        if not self.enabled:
            return
        self.bar = tqdm(
            total=self.t_stop - self.t_start,
            initial=float(sim.t) - self.t_start,
            desc=self.label,
            unit="s(sim)",
            unit_scale=False,
            file=sys.stderr,
            mininterval=0.5,
            bar_format="{l_bar}{bar}| {n:.4g}/{total:.4g} s [{elapsed}<{remaining}{postfix}]",
        )

    def on_step(self, sim, record) -> None:
        if self.bar is None:
            return
        self.rejected += int(getattr(record, "rejected", 0) or 0)
        self.bar.n = float(record.t) - self.t_start  # set, not add: no drift from float sums
        self.bar.set_postfix_str(f"H={record.H:.3g} it={record.iterations} rej={self.rejected}", refresh=False)
        self.bar.update(0)

    def on_end(self, sim) -> None:
        self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
