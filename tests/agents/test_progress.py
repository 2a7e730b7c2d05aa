"""The one progress bar: never past its total, and complete at the true step count when a run ends early."""

from __future__ import annotations

import io

from agents.progress import Progress


def _bar(total: int, initial: int = 0) -> Progress:
    p = Progress(total, initial, "ppo")
    p.bar.fp = io.StringIO()  # keep the test output clean
    return p


def test_overshooting_batches_end_at_the_steps_run():
    p = _bar(30_000)
    for steps in range(4096, 30_208 + 1, 4096):
        p.update_to(steps)
    p.update_to(30_208)
    assert p.bar.n == 30_000  # never 30,208 / 30,000
    p.close(30_208)
    assert p.bar.n == p.bar.total == 30_208


def test_early_stop_completes_the_bar_at_the_true_count():
    p = _bar(30_000, initial=1_024)
    p.update_to(5_120, eval_success="0.960")
    p.close(5_120)
    assert p.bar.n == p.bar.total == 5_120  # not frozen at 17 %


def test_interrupted_bar_keeps_its_total():
    p = _bar(30_000)
    p.update_to(8_192)
    p.close(8_192, finished=False)
    assert (p.bar.n, p.bar.total) == (8_192, 30_000)
