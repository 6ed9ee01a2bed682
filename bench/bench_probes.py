"""Per-probe cost of the probe study (studies/probes/probes.toml), one probe at a time.

Why: issue 11 asks for the whole probe study on cached networks in ≤ 10 min on 2 cores,
every probe vectorised over units and trials. This runs each probe config of the study
on its run's network, as the study would (same configs, one torch thread), and prints
seconds per probe and the total. By default the networks are freshly initialised, so the
figure needs no trained tables; but untrained networks end their rollouts at other
lengths than trained ones (recurrent ones mostly stop at once), so probes that drive the
arm (lesion, time-course) cost differently there: ``--trained`` times the trained
networks from the cache (training any the cache lacks, so run the tables first).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from _common import ROOT, timed
from callosum.framework.plugins import registry
from callosum.framework.probes.run import ProbeJob, context
from callosum.framework.learn.trained import build_network, trained_network
from callosum.framework.study import load_study

TARGET_S = 600.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", type=Path, default=ROOT / "studies" / "probes" / "probes.toml")
    parser.add_argument("--trained", action="store_true", help="use the trained networks (cache)")
    parser.add_argument("--only", nargs="*", default=None, help="probe names to time (default: all)")
    parser.add_argument("--runs", nargs="*", type=int, default=None, help="run indices to time (default: all)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    study = load_study(args.study)
    total, lines = 0.0, []
    with tempfile.TemporaryDirectory() as tmp:
        for i, spec in enumerate(study.runs):
            if args.runs is not None and i not in args.runs:
                continue
            body, task = spec.component("body"), spec.component("task")
            model = trained_network(spec, body, task, Path(tmp))[0] if args.trained else build_network(spec, body, task)
            for ref in spec.probes:
                if args.only is not None and ref.name not in args.only:
                    continue
                job = ProbeJob(spec, ref, Path(tmp) / spec.key)
                ctx = context(job, model)
                probe = registry().get("probe", ref.name).build(ref.params)
                result, seconds = timed(lambda: probe.run(ctx))
                total += seconds
                lines.append(f"{spec.label:40s} {ref.name:20s} {seconds:8.2f} s {len(result.rows):8d} rows")
                print(lines[-1], flush=True)
    nets = "trained" if args.trained else "untrained"
    verdict = "PASS" if total <= TARGET_S else "FAIL"
    print(f"probe study ({nets} networks, {len(lines)} probes): {total:.1f} s; target ≤ {TARGET_S:.0f} s: {verdict}")


if __name__ == "__main__":
    main()
