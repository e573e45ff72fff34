"""The paper's findings, and comparisons with the baselines beyond it, as checks on the
statistics of one speaker, speed and set.

Each finding is a list of pairs (a, b) read as "experiment a has a lower mean RMS than b"
(for "≈", "a and b do not differ"). A pair is judged with Tukey's HSD (family-wise 95 %):

* ``holds``      — mean(a) < mean(b) and the difference is significant;
* ``reversed``   — mean(a) > mean(b) and significant;
* ``no difference`` — not significant (for "≈" this is what the paper claims).

A finding *holds* when all its pairs do, *partly* when some do, *does not hold* otherwise.
Nothing here depends on which answer comes out.
"""

from __future__ import annotations

from dataclasses import dataclass

from .stats import Analysis

ALPHA = 0.05

#: (key, title, kind, pairs); kind "lower" (a < b) or "equal" (a ≈ b). Experiment numbers are
#: Table 4's: 0–3 static centres, 4–9 coarticulated Types 1–3, 10–15 enhanced.
FINDINGS = (
    (
        "constraints-beat-spline",
        "constraints beat spline for the same visemes",
        "lower",
        ((1, 0), (2, 0), (3, 0), (7, 4), (8, 5), (9, 6)),
    ),
    (
        "coarticulated-beat-static",
        "coarticulated visemes beat static ones",
        "lower",
        ((4, 0), (5, 0), (6, 0), (7, 1), (8, 2), (9, 3), (13, 10), (14, 11), (15, 12)),
    ),
    (
        "type3-type2-type1",
        "Type 3 <= Type 2 <= Type 1",
        "lower",
        ((5, 4), (6, 5), (8, 7), (9, 8), (14, 13), (15, 14), (2, 1), (3, 2), (11, 10), (12, 11)),
    ),
    ("enhanced-t3-equals-coart-t3", "enhanced Type 3 ≈ coarticulated Type 3", "equal", ((15, 9),)),
    (
        "enhanced-static-beat-static",
        "enhanced static visemes beat static ones",
        "lower",
        ((10, 1), (11, 2), (12, 3)),
    ),
    (
        "coarticulated-beat-enhanced-static",
        "coarticulated visemes beat enhanced static ones",
        "lower",
        ((7, 10), (8, 11), (9, 12)),
    ),
    # beyond the paper: the same centres drawn by other baselines (configs/experiments.toml)
    (
        "constraints-beat-interpolating-spline",
        "constraints beat the interpolating spline through the same centres",
        "lower",
        ((1, 16), (2, 16), (3, 16), (7, 17), (8, 18), (9, 19)),
    ),
    (
        "constraints-beat-dominance",
        "constraints beat fitted dominance functions (T1 vs per viseme, T3 vs per context)",
        "lower",
        ((7, 20), (9, 21), (15, 21)),
    ),
    (
        "constraints-beat-task-dynamics",
        "constraints beat task dynamics driven by the same centres",
        "lower",
        ((1, 22), (7, 23), (9, 24)),
    ),
)


@dataclass(frozen=True)
class PairVerdict:
    a: int
    b: int
    mean_a: float
    mean_b: float
    diff: float
    p: float
    verdict: str  # holds | reversed | no difference

    @property
    def relative(self) -> float:
        """(mean_a - mean_b) / mean_b."""
        return self.diff / self.mean_b if self.mean_b else float("nan")


@dataclass(frozen=True)
class FindingVerdict:
    key: str
    title: str
    kind: str
    pairs: tuple[PairVerdict, ...]
    verdict: str  # holds | partly | does not hold | not evaluated

    def supported(self) -> int:
        want = "holds" if self.kind == "lower" else "no difference"
        return sum(p.verdict == want for p in self.pairs)


def judge_pair(analysis: Analysis, a: int, b: int, alpha: float = ALPHA) -> PairVerdict:
    c = analysis.pair(a, b)
    if c.p < alpha:
        verdict = "holds" if c.diff < 0 else "reversed"
    else:
        verdict = "no difference"
    return PairVerdict(a, b, analysis.mean(a), analysis.mean(b), c.diff, c.p, verdict)


def judge(analysis: Analysis | None, alpha: float = ALPHA) -> list[FindingVerdict]:
    """The four findings on one Analysis (pairs whose experiments were not run are skipped)."""
    out = []
    for key, title, kind, pairs in FINDINGS:
        if analysis is None:
            out.append(FindingVerdict(key, title, kind, (), "not evaluated"))
            continue
        have = {g.experiment for g in analysis.groups}
        verdicts = tuple(
            judge_pair(analysis, a, b, alpha) for a, b in pairs if a in have and b in have
        )
        want = "holds" if kind == "lower" else "no difference"
        n_ok = sum(v.verdict == want for v in verdicts)
        if not verdicts:
            overall = "not evaluated"
        elif n_ok == len(verdicts):
            overall = "holds"
        elif n_ok:
            overall = "partly"
        else:
            overall = "does not hold"
        out.append(FindingVerdict(key, title, kind, verdicts, overall))
    return out
