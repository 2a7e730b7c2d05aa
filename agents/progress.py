"""One progress bar for every agent (tqdm), ending at the true step count on an early stop or an overshoot."""

from __future__ import annotations

from typing import Any

from tqdm.auto import tqdm

from agents import interrupt


class Progress:
    """A tqdm bar over env steps from `initial` to `total`.

    SB3 and the JAX agents advance in whole batches, so a run can end past `total` (30,208 of
    30,000) or well before it (an early stop): `close` sets the total to the steps actually run
    when it ends otherwise than interrupted, so the bar never stops at 17 % or reads 101 %.
    """

    def __init__(self, total: int, initial: int, desc: str) -> None:
        self.bar = tqdm(total=total, initial=initial, unit="step", unit_scale=True, desc=desc, mininterval=1.0,
                        dynamic_ncols=True)  # fmt: skip
        interrupt.bar_open = True

    def update_to(self, steps: int, **postfix: Any) -> None:  # noqa: ANN401
        """Show `steps` env steps done (never more than the total) and `postfix` values."""
        self.bar.update(min(steps, self.bar.total) - self.bar.n)
        if postfix:
            self.bar.set_postfix(postfix, refresh=False)

    def close(self, steps: int, finished: bool = True) -> None:
        """End the bar at `steps`; a finished run (early stop included) shows it complete."""
        if finished:
            self.bar.total = steps
        self.bar.n = min(steps, self.bar.total)
        self.bar.refresh()
        self.bar.close()
        interrupt.bar_open = False
