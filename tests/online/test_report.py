"""The DAgger summary table: success per skill and iteration, the suite mean and mean return."""

from __future__ import annotations

from mopa_rl.online.report import summary_table


def _row(k: int, a: float, b: float, rets: tuple[float, float] | None) -> dict:
    skills = {"MiniHAB-PickApple-v0": {"mean": a}, "MiniHAB-CloseDrawer-v0": {"mean": b}}
    if rets is not None:
        for s, r in zip(skills.values(), rets, strict=True):
            s["mean_return"] = r
    return {"iteration": k, "mean": (a + b) / 2, "skills": skills}


def test_summary_table_rows_per_iteration_with_mean_return() -> None:
    table = summary_table(
        {"iterations": [_row(0, 5.0, 20.0, None), _row(1, 15.0, 40.0, (30.0, 51.0))]}
    ).splitlines()
    assert table[0] == "| iteration | PickApple | CloseDrawer | mean | mean return |"
    assert table[1] == "|---|---|---|---|---|"
    # Results written before returns were recorded show "-", not a made-up number.
    assert table[2] == "| 0 | 5.0 | 20.0 | 12.5 | - |"
    assert table[3] == "| 1 | 15.0 | 40.0 | 27.5 | 40.5 |"
