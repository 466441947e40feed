"""The paper's own numbers, as data, so a report can set ours beside them (``bcpo report --table
vs-paper``).  Copied from the LaTeX source (``shared/paper``): Table 2 (``tab:testing-results``: asymptotic
test return at ~5e5 steps, mean ± coefficient of variation over five seeds), Table 6
(``tab:training-results``: the same on the training contexts) and Sec. 7.2's sample-efficiency sentence
(steps at which BCPO reaches 80 % of its final score).  Only the eight algorithms of the paper; SAC (Fig. 3)
has no table.
"""

from __future__ import annotations

ENVS = ("cartpole", "hopper", "walker2d", "halfcheetah", "ant", "humanoid")


def _rows(table: dict[str, list[tuple[float, float]]]) -> dict[tuple[str, str], tuple[float, float]]:
    return {(a, e): v for a, vals in table.items() for e, v in zip(ENVS, vals, strict=True)}


TABLE2: dict[tuple[str, str], tuple[float, float]] = _rows({
    # (mean, CoV) per task, in the column order of ENVS
    "bcpo": [(365.18, 0.11), (1233.72, 0.11), (1652.02, 0.09), (3129.05, 0.07), (1964.57, 0.17),
             (2105.60, 0.08)],
    "dr": [(383.56, 0.09), (1266.34, 0.15), (1715.50, 0.10), (2449.73, 0.07), (1685.28, 0.31),
           (2018.49, 0.13)],
    "rr": [(336.83, 0.11), (1153.56, 0.10), (1544.74, 0.17), (2832.10, 0.18), (1716.06, 0.22),
           (2080.35, 0.11)],
    "space": [(243.05, 0.28), (1170.31, 0.10), (1762.86, 0.10), (2598.73, 0.11), (1530.62, 0.29),
              (1998.17, 0.13)],
    "spdrl": [(293.64, 0.21), (1153.27, 0.24), (1389.91, 0.18), (2614.98, 0.24), (1539.81, 0.26),
              (1386.59, 0.25)],
    "mse": [(9.62, 0.14), (31.11, 0.52), (31.80, 2.86), (-149.57, 0.20), (-3.96, 43.07), (101.24, 0.51)],
    "obsaug": [(418.77, 0.07), (1477.30, 0.11), (1742.24, 0.10), (2178.13, 0.09), (102.03, 0.96),
               (698.31, 0.28)],
    "pearl": [(295.90, 0.14), (1103.79, 0.12), (1558.95, 0.19), (975.82, 0.69), (1740.66, 0.23),
              (1875.71, 0.15)],
})
"""Table 2: asymptotic return on the test contexts κ ∈ [0.5, 2.5]."""

TABLE6: dict[tuple[str, str], tuple[float, float]] = _rows({
    "bcpo": [(432.42, 0.29), (1470.18, 0.14), (1739.81, 0.16), (3594.81, 0.09), (1739.75, 0.41),
             (2108.11, 0.16)],
    "dr": [(429.17, 0.13), (1331.84, 0.23), (1741.38, 0.24), (2467.62, 0.08), (1688.53, 0.42),
           (2129.27, 0.18)],
    "rr": [(353.18, 0.37), (1216.75, 0.24), (1621.16, 0.18), (2857.3, 0.19), (1665.98, 0.45),
           (2161.46, 0.16)],
    "space": [(260.09, 0.75), (1359.44, 0.21), (1928.08, 0.15), (2878.14, 0.14), (1497.96, 0.45),
              (2102.5, 0.16)],
    "spdrl": [(451.18, 0.05), (1484.02, 0.13), (1529.02, 0.22), (3251.23, 0.18), (1576.71, 0.45),
              (2200.98, 0.13)],
    "mse": [(410.95, 0.3), (1167.83, 0.25), (1346.4, 0.1), (1505.33, 0.55), (1525.63, 0.42),
            (1601.91, 0.34)],
    "obsaug": [(454.38, 0.18), (1587.67, 0.16), (1887.55, 0.05), (2266.09, 0.09), (7.93, 6.18),
               (726.1, 0.41)],
    "pearl": [(313.22, 0.47), (1160.73, 0.28), (1687.12, 0.18), (1012.33, 0.72), (1814.71, 0.37),
              (2025.95, 0.19)],
})
"""Table 6: asymptotic return on each algorithm's training contexts."""

BCPO_80_STEPS: dict[str, int] = dict(zip(ENVS, (30_000, 60_000, 90_000, 70_000, 110_000, 140_000),
                                         strict=True))
"""Sec. 7.2: "BCPO reaches [80 % of its final score] in 30 k / 60 k / 90 k / 70 k / 110 k / 140 k
environment steps" (CartPole, Hopper, Walker2d, Cheetah, Ant, Humanoid).  The same sentence says DR
"requires 2-3x more data" and SPaCE/SPDRL are "another 30-50 k steps slower"; those are ranges, not cells."""

DR_80_MULTIPLE = (2.0, 3.0)
"""Sec. 7.2: DR needs 2-3x BCPO's steps to the same 80 % target."""


def table(split: str) -> dict[tuple[str, str], tuple[float, float]]:
    """Table 2 (``test``) or Table 6 (``train``)."""
    if split == "test":
        return TABLE2
    if split == "train":
        return TABLE6
    raise ValueError(f"the paper has tables for the test and train splits, not {split!r}")


def paper_rank(split: str, algo: str, env: str) -> int | None:
    """The cell's rank in its column of the paper's table (1 = best), None when the paper has no cell."""
    t = table(split)
    if (algo, env) not in t:
        return None
    col = sorted((v[0] for (a, e), v in t.items() if e == env), reverse=True)
    return col.index(t[algo, env][0]) + 1
