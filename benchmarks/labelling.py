"""Labelling accuracy, Type 1/2/3 centres against the simulator's truth, and stage speed.

For each speaker (female, male) and speed (100, 200 spm) a corpus is simulated in memory
(static visemes + 144 VCV items x reps + the 5 words x reps, with measurement noise), labelled
automatically from its curves and beats only, and a library extracted from the auto labels. One
line each:

* label error in frames (300 fps) against the simulator's true instants, VCV takes: median and
  95th percentile over the *visible* visemes (where the curve turns or dwells, the figure the
  issue asks for), over the *determinate* ones (visible, and not moved by the speaker's timing
  jitter: ``Utterance.determinate``), over *all* visemes (including those no labeller can find
  from curves, e.g. the carrier /t/ leaving rest, whose truth is merely the scheduled instant),
  and against the raw curve's speed minimum (the convention before the 10 Hz band limit,
  same windows and dip rule);
* the mean distance (7-PC Euclidean, over every item and position V1, C, V2) of Type 1, 2 and
  3 centres to the true in-context values (``SyntheticSpeaker.nominal(plan).produced_pc``: the
  noise-free, jitter-free value realised in that context), and to the mean of the executions'
  in-context *targets* (``targets_pc``, which the dynamics undershoot);
* label errors of the word takes (Table 6 words x reps), visible and determinate visemes;
* wall and CPU time of labelling (1440 VCV + 50 word + 14 static takes) + extraction (the
  library uses the VCV and static takes, as in the paper).

Run: ``.venv/bin/python benchmarks/labelling.py [--reps N] [--speakers female,male]
[--speeds 100,200]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from visemecap.corpus import load_corpus  # noqa: E402
from visemecap.simulators.corpus import simulate_session  # noqa: E402
from visemecap.simulators.speaker import SyntheticSpeaker  # noqa: E402
from visemecap.toolkit.extraction.labelling import TakeInput, label_takes  # noqa: E402
from visemecap.toolkit.extraction.library import POSITIONS, LabelledTake, extract_library  # noqa: E402


def take_inputs(session) -> list[TakeInput]:
    """The session's takes as the labeller sees them: measured curves, beats, prompt."""
    beats = session.beat_times_s
    out = []
    for t in session.takes:
        sel = (beats >= t.start_s - 1e-6) & (beats <= t.end_s + 1e-6)
        b = beats[sel] - t.start_s if t.kind != "static" else np.empty(0)
        out.append(
            TakeInput(
                t.take_id,
                t.kind,
                t.item,
                t.sequence,
                t.speed_spm,
                t.utterance.times_s,
                t.measured_pcs,
                b,
            )
        )
    return out


def centre_distances(lib, speaker: SyntheticSpeaker, session, speed: int, corpus):
    """Mean 7-PC distance of Type 1/2/3 centres to the true in-context values and to the
    mean in-context targets, over items x positions V1, C, V2."""
    items = sorted({t.item for t in session.takes if t.kind == "vcv"})
    nominal = {
        it: speaker.nominal(speaker.vcv_plan(corpus.item(it), speed, 1)).produced_pc for it in items
    }
    targets: dict[str, list] = {}
    for t in session.takes:
        if t.kind == "vcv":
            targets.setdefault(t.item, []).append(t.utterance.targets_pc)
    d = {1: [], 2: [], 3: []}
    dt = {1: [], 2: [], 3: []}
    for it in items:
        seq = corpus.item(it).sequence
        tmean = np.mean(targets[it], axis=0)
        for p in (1, 2, 3):
            pos, v = POSITIONS[p], seq[p]
            keys = {
                1: ("type1", v),
                2: ("type2", f"{v}:{pos}" if corpus.visemes[v].is_vowel else v),
                3: ("type3", f"{it}:{pos}"),
            }
            for level, (typ, key) in keys.items():
                c = lib.cell(typ, key).centre
                d[level].append(np.linalg.norm(c - nominal[it][p]))
                dt[level].append(np.linalg.norm(c - tmean[p]))
    return (
        {k: float(np.mean(v)) for k, v in d.items()},
        {k: float(np.mean(v)) for k, v in dt.items()},
    )


def run(speaker_name: str, speed: int, reps: int, seed: int) -> str:
    corpus = load_corpus()
    session = simulate_session(
        speaker_name, speed, seed=seed, reps=reps, plan=("static", "vcv", "words")
    )
    inputs = take_inputs(session)
    w0, c0 = time.perf_counter(), time.process_time()
    labels = label_takes(inputs, corpus)
    lt = [
        LabelledTake(
            i.take_id, i.kind, i.item, i.sequence, i.times_s, i.pcs, lab.instants_s, "auto"
        )
        for i, lab in zip(inputs, labels)
        if lab.ok and i.kind != "word"
    ]
    lib = extract_library(lt, speaker_name, speed, corpus=corpus)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0

    def errors(kind, instants=None):
        """|label - truth| (frames) of the takes of ``kind``, with the truth's flags."""
        e, vis, det = [], [], []
        for t, lab in zip(session.takes, labels):
            if t.kind == kind and lab.ok:
                u = t.utterance
                truth, v, d = (
                    (u.instants_s, u.visible, u.determinate) if instants is None else instants(u)
                )
                e.append(np.abs(lab.instants_s - truth) * session.fps)
                vis.append(v)
                det.append(d)
        return np.concatenate(e), np.concatenate(vis), np.concatenate(det)

    def stats(x):
        return f"median {np.median(x):.2f} p95 {np.percentile(x, 95):.2f}"

    sp = SyntheticSpeaker(speaker_name, seed=seed, fps=session.fps, corpus=corpus)
    e, v, d = errors("vcv")
    e_raw, v_raw, _ = errors("vcv", lambda u: sp.production_instants(u, cutoff_hz=None))
    we, wv, wd = errors("word")
    n_vcv = sum(t.kind == "vcv" for t in session.takes)
    n_word = sum(t.kind == "word" for t in session.takes)
    flagged = sum(1 for t, lab in zip(session.takes, labels) if not lab.ok)
    dist, dist_t = centre_distances(lib, sp, session, speed, corpus)
    order = "yes" if dist[3] < dist[2] < dist[1] else "NO"
    order_t = "yes" if dist_t[3] < dist_t[2] < dist_t[1] else "NO"
    return (
        f"{speaker_name} {speed} spm: label error (frames) visible {stats(e[v])} "
        f"(n={v.sum()}); determinate {stats(e[d])} (n={d.sum()}, {100 * d.sum() / v.sum():.0f}% "
        f"of visible); all {stats(e)} (n={len(e)}); against the raw-speed minimum, visible "
        f"{stats(e_raw[v_raw])}; words: visible {stats(we[wv])}, determinate "
        f"{stats(we[wd])} ({100 * wd.sum() / wv.sum():.0f}%); flagged {flagged}/{len(labels)} | "
        f"centre distance to true in-context values T1 {dist[1]:.3f} T2 {dist[2]:.3f} "
        f"T3 {dist[3]:.3f} (T3<T2<T1: {order}); to mean targets T1 {dist_t[1]:.3f} "
        f"T2 {dist_t[2]:.3f} T3 {dist_t[3]:.3f} (T3<T2<T1: {order_t}) | label {n_vcv} VCV + "
        f"{n_word} word + {len(inputs) - n_vcv - n_word} static takes and extract: "
        f"{wall:.2f} s wall, {cpu:.2f} s CPU"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--speakers", default="female,male")
    ap.add_argument("--speeds", default="100,200")
    args = ap.parse_args(argv)
    for sp in args.speakers.split(","):
        for speed in (int(s) for s in args.speeds.split(",")):
            print(run(sp.strip(), speed, args.reps, args.seed), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
