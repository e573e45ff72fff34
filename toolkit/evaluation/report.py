"""Writing an evaluation: ``report.md``, ``report.html`` (self-contained), ``rms.csv``,
``stats.csv``, ``tukey.csv`` and the PNG figures, into one folder.

CSV layouts (one header line, comma-separated, NaN written empty):

* ``rms.csv``: ``speaker,speed,experiment,set,take_id,pc,rms,corr,dtw`` — one row per
  experiment x take x PC of every set;
* ``stats.csv``: ``speaker,speed,set,test,df1,df2,statistic,p`` — Levene (classic, mean-centred)
  and the one-way ANOVA per speaker, speed and set; for PCs other than 1 the set is written
  ``<set>:pc<N>``;
* ``tukey.csv``: ``speaker,speed,set,pc,experiment_a,experiment_b,mean_diff,ci_low,ci_high,p``;
* ``status.csv``: ``speaker,speed,set,pc,experiment,ok,gamma_raised,infeasible,failed`` counts;
* ``paired.csv``: the design-aware comparison of every finding's pairs (:mod:`.paired`):
  ``speaker,speed,set,pc,finding,experiment_a,experiment_b,n_takes,n_items,mean_diff,ci_low,
  ci_high,p_items,p_equivalence,margin,pair_verdict,finding_verdict``.
"""

from __future__ import annotations

import csv
import math
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as package_version
from pathlib import Path

import numpy as np

from visemecap import kinematics
from visemecap.toolkit.extraction.library import LabelledTake

from . import figures
from .document import Document
from .experiments import experiment_by_number, synthesize_take
from .findings import judge
from .paired import EQUIVALENCE_MARGIN, N_BOOT
from .run import (
    ABLATION_EXPERIMENTS,
    ABLATION_STEP,
    SENSITIVITY_EXPERIMENTS,
    SENSITIVITY_STEP,
    Evaluation,
    SetResult,
)
from .stats import format_p

FIGURE_EXPERIMENTS = (0, 12, 9)  # as in the paper's Figure 5
FIGURE_ITEM = "aNa"  # taNat, as in Figure 5
SET_TITLES = {
    "vcv": "VCV evaluation (in sample, as in the paper)",
    "word": "Word evaluation (Table 6 words, word rules)",
    "vcv-loro": "VCV evaluation, leave-one-repetition-out library (beyond the paper)",
    "vcv-loco": "VCV evaluation, leave-contexts-out library: the item's Type 3 and 4 cells "
    "from coarser data (beyond the paper)",
}


def _num(v, fmt="{:.6g}") -> str:
    return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def _version(package: str) -> str:
    try:
        return package_version(package)
    except PackageNotFoundError:
        return "(version unknown)"


def _set_title(name: str) -> str:
    if name.startswith("vcv-xspk-"):
        return (
            f"VCV evaluation, cross-speaker: {name[len('vcv-xspk-') :]}'s library "
            f"(beyond the paper)"
        )
    if name.startswith("vcv-xspd-"):
        return (
            f"VCV evaluation, cross-speed: the same speaker's library at "
            f"{name[len('vcv-xspd-') :]} spm (beyond the paper)"
        )
    return SET_TITLES.get(name, name)


def _set_label(name: str, pc: int) -> str:
    return name if pc == 1 else f"{name}:pc{pc}"


def _order(ev: Evaluation) -> list[SetResult]:
    sets = ["vcv", "word", "vcv-loro", "vcv-loco"]

    def key(r):
        s = sets.index(r.set) if r.set in sets else len(sets)
        return (s, r.set, r.speaker, r.speed_spm)

    return sorted(ev.results, key=key)


# --------------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------------
def write_csvs(ev: Evaluation, out: Path) -> dict[str, Path]:
    paths = {n: out / f"{n}.csv" for n in ("rms", "stats", "tukey", "status", "paired")}
    with open(paths["rms"], "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["speaker", "speed", "experiment", "set", "take_id", "pc", "rms", "corr", "dtw"])
        for r in _order(ev):
            c = r.columns
            speed = f"{r.speed_spm:g}"
            for e, tid, pc, rms, corr, dist in zip(
                c["experiment"], c["take_id"], c["pc"], c["rms"], c["corr"], c["dtw"]
            ):
                w.writerow(
                    [
                        r.speaker,
                        speed,
                        int(e),
                        r.set,
                        tid,
                        int(pc),
                        _num(float(rms)),
                        _num(float(corr)),
                        _num(float(dist)),
                    ]
                )
    with open(paths["stats"], "w", newline="") as fh, open(paths["tukey"], "w", newline="") as ft:
        w, wt = csv.writer(fh), csv.writer(ft)
        w.writerow(["speaker", "speed", "set", "test", "df1", "df2", "statistic", "p"])
        wt.writerow(
            [
                "speaker",
                "speed",
                "set",
                "pc",
                "experiment_a",
                "experiment_b",
                "mean_diff",
                "ci_low",
                "ci_high",
                "p",
            ]
        )
        for r in _order(ev):
            for pc, a in sorted(r.stats.items()):
                if a is None:
                    continue
                for t in (a.levene, a.anova):
                    w.writerow(
                        [
                            r.speaker,
                            f"{r.speed_spm:g}",
                            _set_label(r.set, pc),
                            t.test,
                            t.df1,
                            t.df2,
                            _num(t.statistic),
                            _num(t.p),
                        ]
                    )
                for c in a.pairs:
                    wt.writerow(
                        [
                            r.speaker,
                            f"{r.speed_spm:g}",
                            r.set,
                            pc,
                            c.a,
                            c.b,
                            _num(c.diff),
                            _num(c.ci_low),
                            _num(c.ci_high),
                            _num(c.p),
                        ]
                    )
    with open(paths["status"], "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "speaker",
                "speed",
                "set",
                "pc",
                "experiment",
                "ok",
                "gamma_raised",
                "infeasible",
                "failed",
            ]
        )
        for r in _order(ev):
            for pc, e, counts in _status_counts(r):
                w.writerow([r.speaker, f"{r.speed_spm:g}", r.set, pc, e, *counts])
    with open(paths["paired"], "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(PAIRED_COLUMNS)
        for r in _order(ev):
            for pc, verdicts in sorted(r.design.items()):
                for f in verdicts:
                    for c in f.pairs:
                        w.writerow(
                            [r.speaker, f"{r.speed_spm:g}", r.set, pc, f.key, c.a, c.b]
                            + [c.n_takes, c.n_items, _num(c.diff), _num(c.ci_low)]
                            + [_num(c.ci_high), _num(c.p), _num(c.p_equivalence)]
                            + [_num(c.margin), c.verdict, f.verdict]
                        )
    return paths


PAIRED_COLUMNS = (
    "speaker",
    "speed",
    "set",
    "pc",
    "finding",
    "experiment_a",
    "experiment_b",
    "n_takes",
    "n_items",
    "mean_diff",
    "ci_low",
    "ci_high",
    "p_items",
    "p_equivalence",
    "margin",
    "pair_verdict",
    "finding_verdict",
)


def _status_counts(r: SetResult):
    c = r.columns
    for pc in sorted(set(int(p) for p in c["pc"])):
        for e in sorted(set(int(x) for x in c["experiment"])):
            m = (c["pc"] == pc) & (c["experiment"] == e)
            s = c["status"][m]
            yield (
                pc,
                e,
                [int(np.sum(s == k)) for k in ("ok", "gamma-raised", "infeasible", "failed")],
            )


# --------------------------------------------------------------------------------------------
# diagnostics used to explain the results
# --------------------------------------------------------------------------------------------
def accel_at_instants(takes: list[LabelledTake], gamma: float, pc: int = 0) -> dict[str, float]:
    """Median |S''| of the recorded curves (Savitzky–Golay) at the labelled instants, per VCV
    position, as a fraction of gamma: how far Eq. 2.7 (S'' = 0 at targets) is from the data."""
    positions = ("t1", "V1", "C", "V2", "t2")
    vals: dict[str, list] = {p: [] for p in positions}
    groups: dict[int, list[LabelledTake]] = {}
    for t in takes:
        if t.kind == "vcv" and len(t.instants_s) == 5:
            groups.setdefault(len(t.times_s), []).append(t)
    for group in groups.values():
        times = group[0].times_s
        fps = 1.0 / float(np.median(np.diff(times)))
        pcs = np.stack([t.pcs[:, pc] for t in group])[..., None]
        acc = kinematics.smooth(pcs, fps, deriv=2)[..., 0]  # (B, n)
        for b, t in enumerate(group):
            a = np.interp(t.instants_s, t.times_s, np.abs(acc[b]))
            for p, v in zip(positions, a):
                vals[p].append(v)
    return {p: float(np.median(v) / gamma) if v else float("nan") for p, v in vals.items()}


# --------------------------------------------------------------------------------------------
# the report
# --------------------------------------------------------------------------------------------
def _figure_take(ev: Evaluation, item: str):
    prefer = [s for s in ev.sessions if (s.speaker, s.speed_spm) == ("male", 200.0)] + ev.sessions
    for s in prefer:
        cand = [t for t in s.of_kind("vcv") if t.item == item]
        if cand:
            return s, sorted(cand, key=lambda t: t.repetition)[0]
    for s in ev.sessions:
        if s.of_kind("vcv"):
            return s, s.of_kind("vcv")[0]
    return None, None


def write_report(
    ev: Evaluation, out, figure_item: str = FIGURE_ITEM, figure_experiments=FIGURE_EXPERIMENTS
) -> dict[str, Path]:
    """Write every output of ``ev`` into folder ``out`` (created); returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = write_csvs(ev, out)
    st = ev.options.settings
    exps = {n: experiment_by_number(n) for n in st.experiments}
    doc = Document("visemecap evaluation report")
    doc.para(
        f"Generated {datetime.now(UTC).isoformat(timespec='seconds')} by visemecap "
        f"{ev.software_version}. {ev.n_takes} take evaluations, each with "
        f"{len(st.experiments)} experiments x {len(st.pcs)} PC(s)."
    )

    # -- inputs and settings ----------------------------------------------------------------
    doc.heading("Inputs")
    rows = []
    for s in ev.sessions:
        kinds = {k: len(s.of_kind(k)) for k in ("static", "vcv", "word")}
        rows.append(
            [
                s.label,
                s.path.name,
                "yes" if s.simulated else "no",
                kinds["static"],
                kinds["vcv"],
                kinds["word"],
                ", ".join(f"{k} {v}" for k, v in sorted(s.label_sources.items())),
                sum(s.unlabelled.values()),
                s.library.takes_used,
                ", ".join(_num(s.gamma[p], "{:.4g}") for p in st.pcs),
            ]
        )
    doc.table(
        [
            "session",
            "file",
            "simulated",
            "static",
            "VCV",
            "word",
            "labels used",
            "unlabelled (skipped)",
            "library takes",
            "gamma per PC (units/s²)",
        ],
        rows,
    )
    doc.para(
        "Labels are the takes' manual labels where they have them, automatic labels "
        "otherwise; the simulator's truth labels are never used."
    )
    doc.heading("Settings")
    d = st.describe()
    doc.bullets(
        [
            f"PCs evaluated: {', '.join(f'PC{p}' for p in d['pcs'])}",
            f"smoothness weight mu = {d['mu']:g} "
            "(mu h³∫S''² dt, h the mean gap between breakpoints)",
            f"gamma rule: {d['gamma_rule']}",
            f"knot placement: {d['knot_placement']} (cubic B-spline, clamped)",
            f"span and boundary: {d['span']}",
            f"Eq. 2.7 (--target-accel): {d['target_accel']}",
            "solver: daqp (exact dense active-set QP, equality constraints eliminated, rows "
            f"normalised), daqp {_version('daqp')}; Table 4's spline (0, 4-6): the "
            "least-curvature (h³∫S''²) cubic spline through the centres on the QP's own knots "
            "(the QP with its constraints off)",
            "baselines beyond Table 4 (16-24): the interpolating cubic spline through the "
            "centres at the instants, at rest at the ends (SciPy CubicSpline, clamped; no "
            "knots, mu or gamma); Cohen-Massaro dominance functions (target, magnitude, rates "
            "before and after the centre, exponent) fitted by least squares on the training "
            "VCV takes of the library, per viseme (20) or per item and position (21; other "
            "sequences use 20's fit); a critically damped second-order system driven by the "
            "centres (omega, lead, hold fitted likewise)",
            f"comparison: RMS, Pearson r, DTW distance (dtaidistance's banded DTW, compiled "
            f"for a take's columns at once and tested equal to dtaidistance "
            f"{_version('dtaidistance')}; Sakoe-Chiba band {d['dtw_window_s']:g} s)",
            "statistics: classic Levene (center = mean), one-way ANOVA, Tukey HSD (95 % "
            "family-wise) over Table 4's 16 experiments, as in the paper; and, deciding the "
            "findings, paired differences per take"
            f" with a 95 % bootstrap interval blocked by item ({N_BOOT} resamples), a "
            "t-test on the item means and TOST equivalence on the item means (margin "
            f"±{100 * EQUIVALENCE_MARGIN:g} % of the reference experiment's mean RMS)",
            f"software version: visemecap {ev.software_version}",
        ]
    )

    # -- per set -------------------------------------------------------------------------------
    figures_done = []
    by_set: dict[str, list[SetResult]] = {}
    for r in _order(ev):
        by_set.setdefault(r.set, []).append(r)
    pcs_shown = sorted({pc for r in ev.results for pc in r.stats})
    for set_name, results in by_set.items():
        doc.heading(_set_title(set_name))
        for pc in pcs_shown:
            have = [(r, r.stats.get(pc)) for r in results if r.stats.get(pc) is not None]
            if not have:
                continue
            tag = f"PC{pc}"
            png = out / f"rms-{set_name}-pc{pc}.png"
            figures.rms_per_experiment(
                [(r.speaker, r.speed_spm, list(a.groups)) for r, a in have],
                png,
                f"{_set_title(set_name)}: mean RMS, {tag}",
                pc,
            )
            figures_done.append(png)
            fig_no = "Figure 3" if set_name == "vcv" else ("Figure 4" if set_name == "word" else "")
            doc.image(
                png,
                f"Mean RMS per experiment, {tag}, error bars ± 1 sd"
                + (f" (like the paper's {fig_no})" if fig_no else ""),
            )
            head = ["experiment"] + [r.label for r, _a in have]
            rows = []
            for e in st.experiments:
                row = [exps[e].label]
                for _r, a in have:
                    g = next((g for g in a.groups if g.experiment == e), None)
                    row.append("—" if g is None else f"{g.mean:.3f} ± {g.sd:.3f} (n={g.n})")
                rows.append(row)
            doc.para(f"Mean RMS ± sd per experiment, {tag}:")
            doc.table(head, rows)
            cols_r = []
            for e in st.experiments:
                row = [str(e)]
                for r, _a in have:
                    m = (r.columns["pc"] == pc) & (r.columns["experiment"] == e)
                    corr = np.nanmean(r.columns["corr"][m]) if m.any() else np.nan
                    dist = np.nanmean(r.columns["dtw"][m]) if m.any() else np.nan
                    row.append(
                        f"r {_num(float(corr), '{:.3f}')}, DTW {_num(float(dist), '{:.2f}')}"
                    )
                cols_r.append(row)
            if st.span == "take":
                utt = []
                for e in st.experiments:
                    row = [str(e)]
                    for r, _a in have:
                        m = (r.columns["pc"] == pc) & (r.columns["experiment"] == e)
                        row.append(
                            _num(
                                float(np.nanmean(r.columns["rms_utterance"][m]))
                                if m.any()
                                else float("nan"),
                                "{:.3f}",
                            )
                        )
                    utt.append(row)
                doc.para(
                    f"Mean RMS over the labelled span only (first to last labelled instant; "
                    f"the curves are the same, the rest before and after the utterance is "
                    f"left out), {tag}:"
                )
                doc.table(head, utt)
            doc.para(f"Mean Pearson r and mean DTW distance per experiment, {tag}:")
            doc.table(head, cols_r)
            table_no = "Table 5" if set_name == "vcv" else ("Table 7" if set_name == "word" else "")
            doc.para(
                f"ANOVA on the experiment and classic Levene test, {tag}"
                + (f" (laid out like the paper's {table_no})" if table_no else "")
                + ":"
            )
            doc.table(
                ["speaker", "ANOVA", "F", "significance", "Levene W", "Levene p"],
                [
                    [
                        f"{r.speaker.capitalize()} ({r.speed_spm:g} spm)",
                        f"F({a.anova.df1},{a.anova.df2})",
                        f"{a.anova.statistic:.3f}",
                        format_p(a.anova.p),
                        f"W({a.levene.df1},{a.levene.df2}) = {a.levene.statistic:.3f}",
                        format_p(a.levene.p),
                    ]
                    for r, a in have
                ],
            )
            _status_para(doc, results, pc)
            _findings(doc, have, set_name, tag, pc)

    # -- Figure 5 ---------------------------------------------------------------------------------
    sess, take = _figure_take(ev, figure_item)
    if take is not None:
        doc.heading("Recorded and synthetic curves of one take")
        from .inputs import select_pcs

        t1 = select_pcs(take, st.pcs)
        times, rec, syn = synthesize_take(
            t1, sess.library, sess.speed_spm, list(figure_experiments), st, sess.gamma
        )
        png = out / "curves-take.png"
        figures.curves_of_take(
            times,
            rec,
            syn,
            take.instants_s,
            take.sequence,
            png,
            f"{sess.label}, take {take.take_id} ('t{take.item}t'): PC{st.pcs[0] + 1}",
            st.pcs[0] + 1,
        )
        figures_done.append(png)
        doc.image(
            png,
            f"PC{st.pcs[0] + 1} of take {take.take_id} ({sess.label}) against "
            f"experiments {', '.join(map(str, figure_experiments))} (like the paper's "
            f"Figure 5); dotted lines: labelled instants",
        )

    # -- sensitivity ----------------------------------------------------------------------------
    if ev.sensitivity:
        _sensitivity(doc, ev)

    # -- explanations ---------------------------------------------------------------------------
    _explanations(doc, ev)

    if ev.errors:
        doc.heading("Takes not evaluated")
        doc.bullets(
            [
                f"{sp} {v:g} spm, {name}: {len(errs)} takes, e.g. {next(iter(errs))}: "
                f"{next(iter(errs.values()))}"
                for (sp, v, name), errs in ev.errors.items()
            ]
        )
    doc.heading("Files")
    doc.bullets([f"{p.name}" for p in paths.values()] + [p.name for p in figures_done])

    md = out / "report.md"
    md.write_text(doc.markdown(out))
    html_path = out / "report.html"
    html_path.write_text(doc.html())
    return {
        "report.md": md,
        "report.html": html_path,
        **{f"{k}.csv": v for k, v in paths.items()},
        **{p.name: p for p in figures_done},
    }


def _sensitivity(doc: Document, ev: Evaluation) -> None:
    """Table "Sensitivity": mean RMS of the sensitivity experiments over the settings grid, and
    one sentence per session computed from it."""
    exps = SENSITIVITY_EXPERIMENTS
    doc.heading("Sensitivity of the constraint experiments to their settings")
    doc.para(
        f"Table S: mean RMS on PC{ev.options.settings.pcs[0] + 1} of every "
        f"{SENSITIVITY_STEP}th VCV take, for the constraint experiments 7 and 9 and the "
        f"splines through the same centres (4, 6: least-curvature on the QP's knots; 17, 19: "
        f"interpolating), over Eq. 2.7 (as printed / zero velocity: S' = 0 at the targets "
        f"instead / off) x the percentile of the data gamma x mu x knots per gap. The "
        f"interpolating splines do not depend on any of these."
    )
    doc.table(
        ["session", "Eq. 2.7", "gamma pct", "mu", "knots/gap", "n takes"]
        + [f"exp. {e}" for e in exps],
        [
            [
                label,
                v["target_accel"],
                f"{v['gamma_percentile']:g}",
                f"{v['mu']:g}",
                str(v["knots_per_gap"]),
                str(n),
            ]
            + [f"{m[e]:.3f}" for e in exps]
            for label, v, m, n in ev.sensitivity
        ],
    )
    by: dict = {}
    for label, v, m, _n in ev.sensitivity:
        by.setdefault(label, []).append((v, m))
    lines = []
    for label, rows in by.items():
        best = min(rows, key=lambda r: r[1][9])
        v, m = best
        beats = [e for e in (6, 19) if m[9] < m[e]]
        lines.append(
            f"{label}: the lowest mean RMS of experiment 9 in Table S is {m[9]:.3f} "
            f"(Eq. 2.7 {v['target_accel']}, gamma percentile {v['gamma_percentile']:g}, mu "
            f"{v['mu']:g}, {v['knots_per_gap']} knots per gap); with those settings it is "
            + (
                "below " + " and ".join(f"experiment {e} ({m[e]:.3f})" for e in beats)
                if beats
                else f"not below experiments 6 ({m[6]:.3f}) or 19 ({m[19]:.3f})"
            )
            + " (means over the table's takes, not tested)."
        )
    doc.bullets(lines)


def _status_para(doc: Document, results: list[SetResult], pc: int) -> None:
    notes = []
    for r in results:
        counts = {e: c for p, e, c in _status_counts(r) if p == pc}
        raised = {e: c[1] for e, c in counts.items() if c[1]}
        bad = {e: c[2] + c[3] for e, c in counts.items() if c[2] + c[3]}
        if raised:
            notes.append(
                f"{r.label}: gamma raised to the smallest feasible value for "
                + ", ".join(f"exp. {e}: {n}" for e, n in raised.items())
                + " takes"
            )
        if bad:
            notes.append(
                f"{r.label}: infeasible (left out of the statistics) for "
                + ", ".join(f"exp. {e}: {n}" for e, n in bad.items())
                + " takes"
            )
    if notes:
        doc.bullets(notes)
    else:
        doc.para("Every synthesis was feasible at the requested gamma.")


def _verdict_text(f, v) -> str:
    if f.kind == "equal":
        word = {
            "no difference": "no significant difference",
            "holds": f"{v.a} lower",
            "reversed": f"{v.a} higher",
        }[v.verdict]
    else:
        word = {"holds": "yes", "reversed": "REVERSED", "no difference": "n.s."}[v.verdict]
    return (
        f"{v.a} vs {v.b}: {v.mean_a:.3f} vs {v.mean_b:.3f} ({100 * v.relative:+.0f} %, "
        f"p {format_p(v.p)}) {word}"
    )


def _paired_text(c) -> str:
    return (
        f"{c.a} vs {c.b}: {c.mean_a:.3f} vs {c.mean_b:.3f}, diff {c.diff:+.3f} "
        f"[{c.ci_low:+.3f}, {c.ci_high:+.3f}] ({100 * c.relative:+.0f} %, TOST p "
        f"{format_p(c.p_equivalence)}) {c.verdict}"
    )


def _findings(doc: Document, have, set_name: str, tag: str, pc: int) -> None:
    doc.para(
        f"The paper's findings and the baselines beyond it on this set, {tag}. The verdict is "
        f"decided by the design-aware comparison (paired differences per take, 95 % bootstrap "
        f"interval blocked by item, {N_BOOT} resamples; equivalence by TOST on the item means "
        f"with the margin ±{100 * EQUIVALENCE_MARGIN:g} % of the mean RMS of the second "
        f"experiment); the Tukey HSD verdict of the paper's one-way analysis is given beside "
        f"it for comparability. 'a vs b' reads 'experiment a has the lower mean RMS'; the "
        f"bracket is the interval of mean(a − b), the percentage (a − b)/b:"
    )
    rows = []
    for r, a in have:
        tukey = {f.key: f.verdict for f in judge(a)}
        for f in r.design.get(pc, []):
            rows.append(
                [
                    r.label,
                    f.title,
                    f.verdict,
                    tukey.get(f.key, "—"),
                    "; ".join(_paired_text(c) for c in f.pairs),
                ]
            )
    doc.table(["session", "finding", "verdict (paired, by item)", "Tukey", "pairs"], rows)


def _failing(ev: Evaluation, key: str, set_name: str = "vcv", pc: int = 1):
    """(session label, FindingVerdict) where finding ``key`` does not fully hold."""
    out = []
    for r in ev.results:
        if r.set != set_name or not r.design.get(pc):
            continue
        f = next(f for f in r.design[pc] if f.key == key)
        if f.verdict != "holds":
            out.append((r.label, f))
    return out


def _pairs_text(f, want) -> str:
    return ", ".join(
        f"{v.a} vs {v.b} ({v.verdict}, {100 * v.relative:+.1f} %)"
        for v in f.pairs
        if v.verdict != want
    )


#: (finding, the pair verdict it wants, intro, what is known by construction) for the findings
#: other than constraints vs spline (which has its own numbers). Only statements that follow
#: from how the cells are built; the rest is the numbers of each pair.
_WHY = (
    (
        "coarticulated-beat-static",
        "holds",
        "Coarticulated vs static: pairs that do not hold: ",
        "",
    ),
    (
        "type3-type2-type1",
        "holds",
        "Type 3 <= Type 2 <= Type 1: pairs that do not hold: ",
        "Type 2 splits a vowel's and the carrier's cells by position in the item; where a "
        "viseme's cells differ little by position the two types give nearly the same curves "
        "(the percentages above).",
    ),
    (
        "enhanced-t3-equals-coart-t3",
        "equivalent",
        "Enhanced Type 3 vs coarticulated Type 3 are not shown equivalent here: ",
        "The Type 4 limits are the envelope of the accelerations of the item's executions (in "
        "the in-sample set, the evaluated take's among them).",
    ),
)


def _ablation_sentences(ablation) -> list[str]:
    """Per session and pair (7 vs 4, 9 vs 6): the gap to the spline with each variant."""
    out = []
    by = {}
    for label, variant, m, _n in ablation:
        by.setdefault(label, {})[variant] = m
    for label, variants in by.items():
        for c, sp in ((7, 4), (9, 6)):
            parts = [f"{v}: {m[c] - m[sp]:+.3f}" for v, m in variants.items()]
            out.append(f"{label}, experiment {c} minus its spline twin {sp}: " + "; ".join(parts))
    return out


def _out_of_sample(doc: Document, ev: Evaluation, set_name: str, flag: str, what: str, pc: int):
    """In-sample vs out-of-sample mean RMS of the coarticulated experiments, per session."""
    sets = [r for r in ev.results if r.set == set_name]
    if not sets:
        doc.para(f"({flag} was not run.)")
        return

    def mean(r, e):
        m = (r.columns["pc"] == pc) & (r.columns["experiment"] == e)
        return float(np.nanmean(r.columns["rms"][m])) if m.any() else float("nan")

    rows, change = [], {}
    for r in sets:
        base = ev.result(r.speaker, r.speed_spm, "vcv")
        if base is None:
            continue
        for e in (4, 5, 6, 7, 8, 9, 15):
            a, b = mean(r, e), mean(base, e)
            if np.isfinite(a) and np.isfinite(b):
                pct = 100 * (a / b - 1)
                rows.append([r.label, str(e), f"{b:.3f}", f"{a:.3f}", f"{pct:+.0f} %"])
                change.setdefault(e in (6, 9, 15), []).append(pct)
    doc.para(f"In sample against {what} ({set_name}), mean RMS on PC{pc}:")
    doc.table(["session", "experiment", "in-sample", what, "change"], rows)
    if change.get(True) and change.get(False):
        doc.para(
            f"{what.capitalize()}, the mean RMS of the Type 3 experiments (6, 9, 15) changes by "
            f"{min(change[True]):+.0f} to {max(change[True]):+.0f} %, that of the pooled Types "
            f"1-2 (4, 5, 7, 8) by {min(change[False]):+.0f} to {max(change[False]):+.0f} %; "
            f"the findings table of the {set_name} set above says whether the order survives."
        )


def _explanations(doc: Document, ev: Evaluation) -> None:
    """What the data shows where it departs from the paper's order, with the numbers behind."""
    doc.heading("Where the results differ from the paper, and why")
    st = ev.options.settings
    pc = st.pcs[0]
    any_text = False
    bad = _failing(ev, "constraints-beat-spline", pc=pc + 1)
    if bad:
        any_text = True
        doc.para(
            "Constraints vs spline: not everywhere. Pairs that do not hold: "
            + "; ".join(f"{label}: {_pairs_text(f, 'holds')}" for label, f in bad)
            + "."
        )
        items = []
        for s in ev.sessions:
            frac = accel_at_instants(s.takes, float(s.gamma[pc]), pc)
            items.append(
                f"{s.label}: median |S''| of the recorded PC{pc + 1} at the labelled "
                f"instants, as a fraction of gamma: "
                + ", ".join(f"{k} {v:.2f}" for k, v in frac.items())
            )
        doc.para(
            "A possible cause, to be read against the numbers: the constraint model requires "
            "zero acceleration at every target (Eq. 2.7) and bounds |S''| by gamma everywhere "
            "(Eq. 2.6); the splines have neither. Where a recorded viseme is a turning point "
            "of the curve, its acceleration there is away from zero (the medians below, as a "
            "fraction of gamma), while a curve with S'' = 0 at the target has an inflection "
            "there and cannot turn at it. The ablation below and Table S above measure how "
            "much of the gap each setting accounts for; the static-centre pairs (1-3 vs 0) "
            "are in the findings table of each set."
        )
        doc.bullets(items)
        if ev.ablation:
            doc.para(
                f"Ablation (every {ABLATION_STEP}th VCV take, PC{pc + 1}): mean RMS of the "
                f"coarticulated experiments with the constraint groups switched off one at a "
                f"time; the spline twins 4 and 6 do not change."
            )
            doc.table(
                ["session", "variant", "n takes"] + [f"exp. {e}" for e in ABLATION_EXPERIMENTS],
                [
                    [label, variant, str(n)] + [f"{m[e]:.3f}" for e in ABLATION_EXPERIMENTS]
                    for label, variant, m, n in ev.ablation
                ],
            )
            doc.bullets(_ablation_sentences(ev.ablation))
    if st.span == "take":
        rows = []
        for r in ev.results:
            if r.set != "vcv":
                continue
            c = r.columns
            for e in (0, 4, 6, 16, 19, 9):
                m = (c["pc"] == pc + 1) & (c["experiment"] == e)
                if m.any():
                    rows.append(
                        f"{r.label}, experiment {e}: mean RMS {np.nanmean(c['rms'][m]):.3f} over "
                        f"the take, {np.nanmean(c['rms_utterance'][m]):.3f} over the labelled "
                        f"span"
                    )
        doc.para(
            "Rest before and after the utterance: the curves run over the whole take, where "
            "there is no target outside the labelled span. The RMS over the whole take and "
            "over the labelled span only (the tables 'mean RMS over the labelled span only' "
            "above), VCV set; where the first is the higher, the frames outside the utterance "
            "add error:"
        )
        doc.bullets(rows)
    for key, want, intro, why in _WHY:
        bad = _failing(ev, key, pc=pc + 1)
        if bad:
            any_text = True
            doc.para(
                intro
                + "; ".join(f"{label}: {_pairs_text(f, want)}" for label, f in bad)
                + " (paired mean differences (a − b)/b)."
                + (f" {why}" if why else "")
            )
    if not any_text:
        doc.para(
            "On this data every finding of the paper holds on PC1 of the VCV set (the findings "
            "table of the VCV set)."
        )
    counts = [
        int(c.count) for sess in ev.sessions for c in sess.library.cells.get("type3", {}).values()
    ]
    if counts:
        doc.para(
            f"In sample: a Type 3 cell is the mean and range of the executions of the very item "
            f"being evaluated ({int(np.median(counts))} executions per cell, median over the "
            f"libraries' {len(counts)} Type 3 cells), one of which is the evaluated take itself, "
            f"so its centre is closer to the take than a pooled Type 1 or 2 cell partly by "
            f"construction. The leave-one-repetition-out set (--crossval) removes the take "
            f"from its library, the leave-contexts-out set (--loco) the take's whole item."
        )
    for set_name, flag, what in (
        ("vcv-loro", "--crossval", "leave-one-repetition-out"),
        ("vcv-loco", "--loco", "leave-contexts-out"),
    ):
        _out_of_sample(doc, ev, set_name, flag, what, pc + 1)
    levene_bad = [
        r.label
        for r in ev.results
        if r.set == "vcv" and r.stats.get(pc + 1) and r.stats[pc + 1].levene.p < 0.05
    ]
    if levene_bad:
        doc.para(
            "Levene's test rejects equal variances (p < 0.05) for: "
            + ", ".join(levene_bad)
            + ". The paper reads its Levene p = 0.0001 as 'no evidence against "
            "homogeneity', but a p-value that small is evidence against equal variances, so "
            "the one-way ANOVA and Tukey's pooled variance rest on an assumption the data "
            "rejects. The findings tables are decided by the paired comparisons, which compare "
            "each take with itself and assume no equal variances across experiments."
        )
    simulated = [x.label for x in ev.sessions if x.simulated]
    if simulated:
        doc.para(
            "Simulated sessions: " + ", ".join(simulated) + ". The speaker generator that made "
            "them is recorded in each raw session's config (docs/speaker-model.md); nothing "
            "in the evaluation or the simulator was adjusted to produce the paper's order."
        )
