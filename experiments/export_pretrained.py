"""Exports a trained main-job workdir as shipped weights (see unipi_jax.eval.pretrained).

  python -m experiments.export_pretrained --workdir runs/gpu --out pretrained/paint_place \
      --commit COMMIT --command "python -m experiments.reproduce ..." --card "NVIDIA H100 80GB HBM3"

Writes the EMA parameters of DIR/{planner,tsr,idm} (the IDM of DIR/idm_redrawn when the
main job's redraw stage fine-tuned one, with its suction threshold) in bf16 (files of at most
15 MiB), their configs and tokenizers, the environment manifest, PROVENANCE.json
(commit, command, card, date, per-model steps and sizes) and the run's report as
results.md. Evaluate them with `python -m experiments.evaluate --pretrained`.

  python -m experiments.export_pretrained --model_run runs/idm_redrawn --out DIR

exports one training run alone (e.g. an IDM fine-tune) as a shipped model folder,
which `experiments.evaluate --pretrained --idm_dir DIR` reads in place of the shipped one.
"""
import argparse
import datetime
import json
import os
import sys

from experiments.cli import run_main
from unipi_jax.eval import export, pretrained
from unipi_jax.eval import workdir as workdir_lib


def main(argv=None):
  p = argparse.ArgumentParser(prog="python -m experiments.export_pretrained", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--workdir", default=None, help="a main-job workdir (data/, planner/, tsr/, idm/)")
  p.add_argument("--model_run", default=None,
                 help="instead of --workdir: one training run (e.g. an IDM fine-tune) to export alone")
  p.add_argument("--out", required=True)
  p.add_argument("--commit", default="", help="the commit that trained the models")
  p.add_argument("--command", default="", help="the command that trained them")
  p.add_argument("--card", default="", help="the accelerator they were trained on")
  p.add_argument("--dtype", default="bfloat16", choices=pretrained.DTYPES)
  p.add_argument("--max_total_mb", type=float, default=48.0,
                 help="refuse an export larger than this many MB (1e6 bytes)")
  a = p.parse_args(sys.argv[1:] if argv is None else argv)
  if (a.workdir is None) == (a.model_run is None):
    raise ValueError("give exactly one of --workdir (a main-job workdir) and --model_run (one run)")
  if a.model_run is not None:
    if not os.path.exists(os.path.join(a.model_run, "config.json")):
      raise FileNotFoundError(f"--model_run {a.model_run} has no config.json (expected a training run)")
    m = export.export_model(a.model_run, a.out, dtype=a.dtype)
    print(f"{a.model_run}: step {m['step']}, {m['params'] / 1e6:.2f}M parameters, "
          f"{m['bytes'] / 1e6:.1f} MB -> {a.out}")
    return m
  for kind in ("data",) + pretrained.MODELS:
    if not os.path.isdir(os.path.join(a.workdir, kind)):
      raise FileNotFoundError(f"--workdir {a.workdir} has no {kind}/ (expected a main-job workdir)")
  report = os.path.join(a.workdir, "report.md")
  results_md = open(report).read() if os.path.exists(report) else None
  provenance = {"commit": a.commit, "command": a.command, "card": a.card,
                "date": datetime.date.today().isoformat(), "dtype": a.dtype}
  report_json = os.path.join(a.workdir, "report.json")
  if os.path.exists(report_json):  # the run's sampling settings and table travel with the weights
    with open(report_json) as f:
      rep = json.load(f)
    e = rep.get("config", {}).get("eval", {})
    provenance["eval"] = {k: e[k] for k in ("num_steps", "tsr_num_steps", "guidance_weight",
                                            "tsr_guidance_weight", "sampler", "suction_threshold")
                          if k in e}
    provenance["config_name"] = rep.get("config_name")
    provenance["table"] = rep.get("results", {}).get("table")
    if rep.get("results", {}).get("tasks"):   # a multi-task run: its per-task success
      provenance["tasks"] = {t: r["success"] for t, r in rep["results"]["tasks"].items()}
  redrawn = workdir_lib.redrawn_idm(a.workdir)
  if redrawn:
    provenance["idm_fine_tune"] = {k: redrawn[k] for k in (
        "episodes", "t_starts", "from_step", "steps", "suction_threshold") if k in redrawn}
    provenance.setdefault("eval", {})["suction_threshold"] = redrawn["suction_threshold"]
    print(f"idm: the fine-tune on redrawn demos, {redrawn['dir']}")
  summary = export.export_workdir(a.workdir, a.out, provenance=provenance,
                                  results_md=results_md, dtype=a.dtype,
                                  dirs={"idm": redrawn["dir"]} if redrawn else None)
  total = summary["total_bytes"] / 1e6
  for kind in pretrained.MODELS:
    m = summary[kind]
    print(f"{kind}: step {m['step']}, {m['params'] / 1e6:.2f}M parameters, {m['bytes'] / 1e6:.1f} MB")
  print(f"total {total:.1f} MB -> {a.out}")
  if total > a.max_total_mb:
    raise ValueError(f"the export is {total:.1f} MB, over --max_total_mb={a.max_total_mb}")
  return summary


if __name__ == "__main__":
  run_main(main, prog="experiments.export_pretrained")
