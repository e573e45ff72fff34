"""Synthesis solver benchmark: our exact dense QP path (daqp) against SciPy SLSQP on the
same formulation, on realistic problems.

Problems come from the synthetic speaker (simulators.speaker, female preset, seed 0): every VCV
item t-V-C-V-t of Table 3 and every Table 6 word at 100 and 200 spm. Per item (or word) and speed,
REPS executions give Type-3-like targets for PC1: centre = mean of the produced values at the true
instants, range = their min..max, the local limit of each segment (Type 4) = the largest |S''| of
the recorded curves on it; gamma = the data-driven default (95th percentile of |S''| of all curves
of that speed). Each problem is one execution (its own true instants, domain 0..duration, starting
and ending at the recorded rest values) under one constraint variant:

    coart     boundary + ranges + gamma + zero accel at targets    (Table 4: 1-3, 7-9)
    enhanced  coart + local acceleration limits                     (10-15)
    no-2.7    boundary + ranges + gamma
    ranges    boundary + ranges + zero accel, no gamma
    weights   coart with random a_i in [-1, 1]
    tight     coart with gamma 2 % above its smallest feasible value

Both solvers go through the same batch API; our rate is the median of 5 runs, SLSQP's the median
of 5 interleaved chunks of one run (a full SLSQP run takes minutes); a run of ours just before
each chunk gives the ratio again as the median of 5 pairs measured at the same load (the load
of a shared machine changes within the minutes between our runs and SLSQP's). Each rate is
printed per second of wall time and per second of this process's CPU time (the machine is
shared: the CPU figure depends less on what else runs, but not at all only on an idle machine:
other processes on the same caches and virtual cores slow this one's CPU second too). The
per-structure daqp path (solver="daqp-loop", one timing at a time, every column by daqp) is
timed too, as the previous implementation, and the stacked path as vectorised NumPy before its
per-column loops were compiled (tests/toolkit/numpy_stacked.py), its runs interleaved with
ours. The compiled loops are compiled (or loaded from numba's cache) before anything is
timed. Infeasible problems are collected with a diagnosis made on first use; the time to make
all of them is printed separately. Violations are measured on the spline itself on a dense grid
(toolkit.synthesis.check). One printed line per figure.

    .venv/bin/python benchmarks/synth.py [--runs N] [--slsqp-every K] [--no-paper]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from visemecap.corpus import load_corpus, parse_viseme_notation
from visemecap.simulators.speaker import SyntheticSpeaker
from visemecap.toolkit.synthesis import (
    SynthesisConfig,
    Targets,
    gamma_from_curves,
    synthesize_batch,
)
from visemecap.toolkit.synthesis.check import max_violation
from visemecap.toolkit.synthesis.gamma import acceleration, auto_gamma
from visemecap.toolkit.synthesis.problem import build_structure
from visemecap.toolkit.synthesis.reference import CLARABEL_TOL
from visemecap.toolkit.synthesis.stacked import compile_synthesis

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the tests' NumPy path
from tests.toolkit.numpy_stacked import numpy_stacked_path  # noqa: E402

REPS = 4  # executions per item and speed used for the targets
VCV_STRIDE = 2  # every other VCV item of Table 3 (72 per speed) keeps SLSQP's run to minutes
WORD_PROBLEM_REPS = 4
RUNS_OURS, RUNS_LOOP, CHUNKS_SLSQP = 5, 3, 5
WORST = 10  # largest objective differences re-solved by an independent solver
CLARABEL_SAMPLE = 100  # problems of ours checked against clarabel, whatever SLSQP found
PC = 0
MIN_GAP_S = 0.01  # executions whose true instants are not in order (>= 10 ms apart) are skipped


def targets_from(utterances) -> list[Targets]:
    """Type-3-like targets from executions of one item (see module docstring)."""
    produced = np.array([u.produced_pc[:, PC] for u in utterances])  # (reps, n)
    centre = produced.mean(axis=0)
    lower, upper = produced.min(axis=0), produced.max(axis=0)
    seg_acc = np.zeros(len(centre) - 1)
    for u in utterances:
        acc = np.abs(acceleration(u.times_s, u.pcs[:, PC]))
        for i in range(len(seg_acc)):
            sel = (u.times_s >= u.instants_s[i]) & (u.times_s <= u.instants_s[i + 1])
            seg_acc[i] = max(seg_acc[i], acc[sel].max(initial=0.0))
    return [
        Targets(
            u.instants_s,
            centre,
            lower,
            upper,
            accel_bounds=seg_acc,
            start_s=0.0,
            end_s=float(u.times_s[-1]),
            labels=u.sequence,
        )
        if np.all(np.diff(u.instants_s) >= MIN_GAP_S)
        else None
        for u in utterances
    ]


def build_problems():
    corpus = load_corpus()
    speaker = SyntheticSpeaker("female", seed=0)
    rng = np.random.default_rng(0)
    problems, configs, kinds = [], [], []
    skipped = 0
    for speed in corpus.speeds_spm:
        plans, groups = [], []
        for item in corpus.vcv_items[::VCV_STRIDE]:
            groups.append(("vcv", len(plans), 1))
            plans += [speaker.vcv_plan(item, speed, r) for r in range(REPS)]
        for word in corpus.words:
            seq = parse_viseme_notation(word.text, corpus)
            groups.append(("word", len(plans), WORD_PROBLEM_REPS))
            plans += [speaker.word_plan(seq, speed, r) for r in range(REPS)]
        utts = speaker.speak_many(plans)
        gamma = float(gamma_from_curves([(u.times_s, u.pcs[:, PC]) for u in utts])[0])
        for kind, first, n_use in groups:
            execs = utts[first : first + REPS]
            for u, tg in list(zip(execs, targets_from(execs)))[:n_use]:
                if tg is None:
                    skipped += 1
                    continue
                base = SynthesisConfig(
                    gamma=gamma, start_value=float(u.pcs[0, PC]), end_value=float(u.pcs[-1, PC])
                )
                a = rng.uniform(-1, 1, tg.n_targets)
                weighted = Targets(
                    tg.times_s,
                    tg.centre,
                    tg.lower,
                    tg.upper,
                    a=a,
                    accel_bounds=tg.accel_bounds,
                    start_s=tg.start_s,
                    end_s=tg.end_s,
                    labels=tg.labels,
                )
                g_min = float(
                    auto_gamma(build_structure(tg, base), tg, base.with_(gamma="auto"))[0]
                )
                variants = [
                    ("coart", tg, base),
                    ("enhanced", tg, base.with_(local_accel=True)),
                    ("no-2.7", tg, base.with_(zero_accel=False)),
                    ("ranges", tg, base.with_(global_accel=False, gamma=None)),
                    ("weights", weighted, base),
                    ("tight", tg, base.with_(gamma=g_min * 1.02)),
                ]
                for name, t, c in variants:
                    problems.append(t)
                    configs.append(c)
                    kinds.append((kind, speed, name))
    return problems, configs, kinds, skipped


def timed(problems, configs, solver, runs):
    """Median wall and CPU time of ``runs`` full runs, and the last run's results."""
    walls, cpus, out = [], [], None
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        out = synthesize_batch(problems, configs=configs, solver=solver, errors="collect")
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus), out


def timed_against_numpy(problems, configs, runs):
    """``runs`` runs of ours interleaved with as many of the NumPy stacked path: median wall and
    CPU time of each, and the last results of each."""
    walls, cpus, outs = {"ours": [], "numpy": []}, {"ours": [], "numpy": []}, {}
    for _ in range(runs):
        for name in ("ours", "numpy"):
            t0, c0 = time.perf_counter(), time.process_time()
            if name == "ours":
                outs[name] = synthesize_batch(problems, configs=configs, errors="collect")
            else:
                with numpy_stacked_path():
                    outs[name] = synthesize_batch(problems, configs=configs, errors="collect")
            walls[name].append(time.perf_counter() - t0)
            cpus[name].append(time.process_time() - c0)
    med = {k: (statistics.median(walls[k]), statistics.median(cpus[k])) for k in walls}
    return med["ours"], med["numpy"], outs["ours"], outs["numpy"]


def timed_chunks(problems, configs, solver, chunks, between=None):
    """One run split into interleaved chunks (k, k+chunks, ...): the median chunk rates
    (problems per wall second, per CPU second) and every result. Used for SLSQP, too slow for
    several full runs. ``between()``, if given, is called before every chunk and returns a
    (wall, CPU) rate measured then; the medians of the per-chunk ratios rate / chunk rate are
    returned too (None without it)."""
    out: list = [None] * len(problems)
    rates, cpu_rates, ratios, cpu_ratios = [], [], [], []
    for k in range(chunks):
        if between is not None:
            ours, ours_cpu = between()
        idx = list(range(k, len(problems), chunks))
        t0, c0 = time.perf_counter(), time.process_time()
        res = synthesize_batch(
            [problems[i] for i in idx],
            configs=[configs[i] for i in idx],
            solver=solver,
            errors="collect",
        )
        rates.append(len(idx) / (time.perf_counter() - t0))
        cpu_rates.append(len(idx) / (time.process_time() - c0))
        if between is not None:
            ratios.append(ours / rates[-1])
            cpu_ratios.append(ours_cpu / cpu_rates[-1])
        for i, r in zip(idx, res):
            out[i] = r
    paired = (statistics.median(ratios), statistics.median(cpu_ratios)) if ratios else None
    return statistics.median(rates), statistics.median(cpu_rates), out, paired


def load_average() -> str:
    return " ".join(f"{v:.1f}" for v in os.getloadavg())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=RUNS_OURS, help="runs of ours (default 5)")
    ap.add_argument(
        "--slsqp-every",
        type=int,
        default=1,
        metavar="K",
        help="SLSQP on every K-th problem only (a shorter run; default 1: all)",
    )
    ap.add_argument("--no-paper", action="store_true", help="skip the paper iteration's line")
    args = ap.parse_args()
    t0 = time.perf_counter()
    problems, configs, kinds, skipped = build_problems()
    n = len(problems)
    n_vcv = sum(k[0] == "vcv" for k in kinds)
    print(
        f"problems: {n} ({n_vcv} VCV, {n - n_vcv} word problems; 2 speeds; 6 constraint "
        f"variants; PC1; {skipped} executions skipped for out-of-order instants; built in "
        f"{time.perf_counter() - t0:.1f} s)",
        flush=True,
    )
    c0 = time.perf_counter()
    compiled = compile_synthesis()
    print(
        f"compiled loops: {time.perf_counter() - c0:.1f} s ("
        + (f"numba compiled {compiled} functions" if compiled else "numba loaded its cache")
        + "), excluded from every figure"
    )
    load_before = load_average()
    (t_ours, c_ours), (t_np, c_np), ours, before = timed_against_numpy(problems, configs, args.runs)
    t_loop, c_loop, loop = timed(problems, configs, "daqp-loop", RUNS_LOOP)
    on_slsqp = list(range(0, n, args.slsqp_every))

    def ours_now():  # one run of ours just before each SLSQP chunk: the same load for both
        t0, c0 = time.perf_counter(), time.process_time()
        synthesize_batch(problems, configs=configs, errors="collect")
        return n / (time.perf_counter() - t0), n / (time.process_time() - c0)

    rate_ref, cpu_ref, ref_part, (paired, paired_cpu) = timed_chunks(
        [problems[i] for i in on_slsqp],
        [configs[i] for i in on_slsqp],
        "slsqp",
        CHUNKS_SLSQP,
        between=ours_now,
    )
    ref = [None] * n
    for i, r in zip(on_slsqp, ref_part):
        ref[i] = r
    ok_ours = [not isinstance(r, Exception) and r.status == "optimal" for r in ours]
    ok_ref = [r is not None and not isinstance(r, Exception) and r.status == "optimal" for r in ref]
    both = [i for i in range(n) if ok_ours[i] and ok_ref[i]]
    rel_of = {
        i: abs(ours[i].objective[0] - ref[i].objective[0]) / max(abs(ref[i].objective[0]), 1e-12)
        for i in both
    }
    rel = list(rel_of.values())
    viol = [max_violation(r) for r, ok in zip(ours, ok_ours) if ok]
    rate_ours, cpu_ours = n / t_ours, n / c_ours
    print(
        f"problems/s ours (daqp: stacked, certified active-set steps, compiled; median of "
        f"{args.runs} runs): {rate_ours:.0f} per wall second, {cpu_ours:.0f} per CPU second"
    )
    print(
        f"problems/s the stacked path as NumPy (before its loops were compiled; runs interleaved "
        f"with ours): {n / t_np:.0f} per wall second, {n / c_np:.0f} per CPU second; "
        f"ours/NumPy {t_np / t_ours:.2f}x wall, {c_np / c_ours:.2f}x CPU"
    )
    print(
        f"problems/s previous implementation (daqp-loop: per timing, daqp per column; median of "
        f"{RUNS_LOOP} runs): {n / t_loop:.0f} per wall second, {n / c_loop:.0f} per CPU second; "
        f"ours/previous {t_loop / t_ours:.1f}x"
    )
    print(
        f"problems/s SLSQP (median of {CHUNKS_SLSQP} interleaved chunks of one run"
        + (f", every {args.slsqp_every}th problem" if args.slsqp_every > 1 else "")
        + "): "
        f"{rate_ref:.1f} per wall second, {cpu_ref:.1f} per CPU second"
    )
    print(
        f"speed ratio ours/SLSQP: {rate_ours / rate_ref:.0f}x wall, {cpu_ours / cpu_ref:.0f}x CPU "
        f"(the two medians above); {paired:.0f}x wall, {paired_cpu:.0f}x CPU (median of "
        f"{CHUNKS_SLSQP} pairs: a run of ours just before each SLSQP chunk, so both at the same "
        f"load) (goal >= 100x; load average {load_before} before, {load_average()} after)"
    )
    ok_loop = [not isinstance(r, Exception) and r.status == "optimal" for r in loop]
    same = [i for i in range(n) if ok_ours[i] and ok_loop[i]]
    d_loop = max(
        abs(ours[i].objective[0] - loop[i].objective[0]) / max(abs(loop[i].objective[0]), 1e-12)
        for i in same
    )
    print(
        f"ours against the previous implementation: same status on "
        f"{sum(a == b for a, b in zip(ok_ours, ok_loop))} of {n}, largest relative objective "
        f"difference {d_loop:.1e}"
    )
    ok_np = [not isinstance(r, Exception) and r.status == "optimal" for r in before]
    same_np = [i for i in range(n) if ok_ours[i] and ok_np[i]]
    d_np = max(
        abs(ours[i].objective[0] - before[i].objective[0]) / max(abs(before[i].objective[0]), 1e-12)
        for i in same_np
    )
    dx_np = max(
        np.abs(ours[i].control_points - before[i].control_points).max()
        / np.abs(before[i].control_points).max()
        for i in same_np
    )
    print(
        f"ours against the NumPy stacked path: same status on "
        f"{sum(a == b for a, b in zip(ok_ours, ok_np))} of {n}, largest relative objective "
        f"difference {d_np:.1e} (goal < 1e-9), largest control-point difference {dx_np:.1e} of "
        f"the curve's largest"
    )
    top = max(both, key=lambda i: rel_of[i])
    print(
        f"largest relative objective difference where both succeed ({len(rel)} problems): "
        f"{max(rel):.2e} (goal < 1e-6; {sum(r > 1e-6 for r in rel)} above 1e-6, worst: "
        f"{'/'.join(map(str, kinds[top]))})"
    )
    print(f"largest constraint violation of ours on a dense grid: {max(viol):.2e} (goal < 1e-8)")
    worst = sorted(both, key=lambda i: -rel_of[i])[:WORST]
    try:
        third = synthesize_batch(
            [problems[i] for i in worst],
            configs=[configs[i] for i in worst],
            solver="clarabel",
            errors="collect",
        )
        d_ours = max(abs(ours[i].objective[0] / c.objective[0] - 1) for i, c in zip(worst, third))
        d_ref = max(abs(ref[i].objective[0] / c.objective[0] - 1) for i, c in zip(worst, third))
        print(
            f"the {WORST} largest differences re-solved by clarabel (interior point, tol "
            f"{CLARABEL_TOL:.0e}): "
            f"ours within {d_ours:.1e} of it, SLSQP within {d_ref:.1e}"
        )
        sample = [i for i in range(0, n, max(1, n // CLARABEL_SAMPLE)) if ok_ours[i]]
        s_problems = [problems[i] for i in sample]
        s_configs = [configs[i] for i in sample]
        c0 = time.process_time()
        check = synthesize_batch(s_problems, configs=s_configs, solver="clarabel", errors="collect")
        c_clarabel = time.process_time() - c0
        _, c_sample, _ = timed(s_problems, s_configs, "daqp", RUNS_OURS)
        print(
            f"alternative solver on the same {len(sample)} problems: clarabel (interior point, "
            f"sparse KKT, tol {CLARABEL_TOL:.0e}) {len(sample) / c_clarabel:.0f} per CPU second, "
            f"ours {len(sample) / c_sample:.0f} (median of {RUNS_OURS}); ours/clarabel "
            f"{c_clarabel / c_sample:.0f}x; daqp kept"
        )
        pairs = [(i, c) for i, c in zip(sample, check) if not isinstance(c, Exception) and c.ok]
        d_all = [abs(ours[i].objective[0] / c.objective[0] - 1) for i, c in pairs]
        d_prev = [abs(loop[i].objective[0] / c.objective[0] - 1) for i, c in pairs if ok_loop[i]]
        print(
            f"ours against clarabel (tol {CLARABEL_TOL:.0e}: at 1e-12 it stopped up to 7e-9 above "
            f"the exact optimum, not converged; 'Solved' only) on {len(d_all)} of "
            f"{len(sample)} problems sampled evenly: largest relative objective difference "
            f"{max(d_all):.1e} (goal < 1e-9; {sum(d > 1e-9 for d in d_all)} above), the previous "
            f"implementation's {max(d_prev):.1e}"
        )
    except ImportError:
        print("clarabel not installed (dev extra): the largest differences were not re-solved")
    print(
        f"SLSQP failures that ours solved: "
        f"{sum(ok_ours[i] and not ok_ref[i] for i in on_slsqp)} of {len(on_slsqp)}"
    )
    infeasible = [k for r, k in zip(ours, kinds) if isinstance(r, Exception)]
    by_variant = {}
    for k in infeasible:
        by_variant[k[2]] = by_variant.get(k[2], 0) + 1
    t0 = time.perf_counter()
    messages = [str(r) for r in ours if isinstance(r, Exception)]
    t_diag = time.perf_counter() - t0
    print(
        f"infeasible for ours (reported with a diagnosis): {len(infeasible)} of {n} "
        f"{dict(sorted(by_variant.items()))}; making their {len(messages)} diagnoses (on first "
        f"use) took {t_diag:.2f} s"
    )
    if args.no_paper:
        return 0
    # fidelity of the paper's own iteration (Eqs. 2.8-2.10) on the feasible problems
    _, _, paper = timed(problems, configs, "paper", 1)
    excess = [
        p.objective[0] / a.objective[0] - 1
        for p, a, oa in zip(paper, ours, ok_ours)
        if oa and not isinstance(p, Exception) and p.status == "converged"
    ]
    conv = sum(not isinstance(p, Exception) and p.status == "converged" for p in paper)
    print(
        f"paper iteration (Eq. 2.8-2.10): ends feasible on {conv} of {sum(ok_ours)} feasible "
        f"problems; median objective excess over the exact optimum {np.median(excess):.1%}"
    )
    # 7 PCs of a take share one workspace
    take_targets = [
        Targets(
            p.times_s,
            np.repeat(p.centre, 7, 1),
            np.repeat(p.lower, 7, 1),
            np.repeat(p.upper, 7, 1),
            start_s=p.start_s,
            end_s=p.end_s,
        )
        for p, k in zip(problems, kinds)
        if k[2] == "coart"
    ]
    take_cfg = [c for c, k in zip(configs, kinds) if k[2] == "coart"]
    t7, _, _ = timed(take_targets, take_cfg, "daqp", RUNS_OURS)
    print(
        f"7-PC takes/s ours (coart variant, matrices shared by the 7 PCs): "
        f"{len(take_targets) / t7:.0f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
