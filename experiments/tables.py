"""The paper's comparison tables: Table 1 (baselines), Table 2 (multi-task) and Table 3 (ablations).

  python -m experiments.tables --table 1 --workdir runs/tables --config gpu --unipi runs/gpu
  python -m experiments.tables --table 2 --workdir runs/tables --config cliport_gpu
  python -m experiments.tables --table 3 --workdir runs/tables --config gpu --unipi runs/gpu
  python -m experiments.tables --table 1 --workdir /tmp/tables --config quick     # CPU, tiny

`--config.KEY=VALUE` overrides a key of the main-job config for every row. Every row
trains and evaluates into a workdir of its own (WORKDIR/table<N>/<row>/),
resumably: rerunning the command continues the rows that are not finished and
re-uses the finished ones (a row is finished when its results.json was written by
the same settings). `--rows` picks rows; `--time_budget S` gives each row S
seconds (training stops at a checkpoint in time to evaluate; rerun to continue);
`--parallel` trains the baseline rows at once, a process each, on the one accelerator;
`--report_only` writes the table from the rows the workdir holds, running nothing (rows
made on other machines count once their files are unpacked into it).

Table 1, the baselines (experiments/configs/baselines.py, `eval.baselines`):
trained on the demos of WORKDIR/data (the main job's data stage with the same
config; `--data DIR` uses another dataset, e.g. the UniPi run's) and evaluated
by the same harness, on the same fresh scenes (the config's `eval` section: seed,
episodes, batch) as UniPi. Table 3, UniPi's ablations: main jobs
(experiments/reproduce.py) of the same config with one change each:
  no_frame_condition  the video models do not see the observed frame
  no_consistency      the observed frame at the first frame only, zeros elsewhere
  no_hierarchy        no temporal super-resolution: the planner makes the dense plan
Table 2, multi-task transfer: a multi-task main-job config (`cliport_quick`,
`cliport_gpu`: `env` the training suite, `eval.tasks` the held-out tasks); UniPi and
the four baselines train on the training suite's mixed dataset (WORKDIR/data, or
the UniPi row's own) and are evaluated by the same harness on every test task (one
cell per task, `eval.policies.evaluate_tasks`); the columns are the test tasks.
The UniPi row of every table is `--unipi DIR`'s report (a finished main job of the
same config), or, without it, a main job trained as a row.

Writes WORKDIR/table<N>.md and .json (our rows with +- s.e. beside the paper's) and
WORKDIR/table<N>.png (one group of bars per row, one bar per cell).
"""
import argparse
import json
import os
import signal
import subprocess
import sys
import time

from experiments import cli, reproduce
from unipi_jax import atomic
from unipi_jax.envs import suites
from unipi_jax.eval import charts, policies
from unipi_jax.eval import workdir as workdir_lib
from unipi_jax.training.loop import check_sizes, train_and_evaluate

BASELINES_PY = os.path.join(os.path.dirname(os.path.abspath(__file__)), "configs", "baselines.py")
CELLS = (("seen", "place"), ("seen", "relation"), ("novel", "place"), ("novel", "relation"))

# Paper Table 1 (mean +- s.e., %): seen place, seen relation, novel place, novel relation.
PAPER_TABLE1 = {
    "state_bc": ("State + Transformer BC", (19.4, 3.7), (8.2, 2.0), (11.9, 4.9), (3.7, 2.1)),
    "image_bc": ("Image + Transformer BC", (9.4, 2.2), (11.9, 1.8), (9.7, 4.5), (7.3, 2.6)),
    "image_tt": ("Image + TT", (17.4, 2.9), (12.8, 1.8), (13.2, 4.1), (9.1, 2.5)),
    "diffuser": ("Diffuser", (9.0, 1.2), (11.2, 1.0), (12.5, 2.4), (9.6, 1.7)),
    "unipi": ("UniPi", (59.1, 2.5), (53.2, 2.0), (60.1, 3.9), (46.1, 3.0)),
}
# Paper Table 3 (seen instructions; place, relation; no s.e. given).
PAPER_TABLE3 = {
    "no_frame_condition": ("no frame condition", 13.2, 12.4),
    "no_consistency": ("frame condition, no consistency", 52.4, 34.7),
    "no_hierarchy": ("frame condition + consistency, no temporal hierarchy", 53.2, 39.4),
    "unipi": ("UniPi (all three)", 59.1, 53.2),
}
ABLATIONS = {
    "no_frame_condition": ("--config.planner.model.overrides.frame_condition=none",
                           "--config.tsr.model.overrides.frame_condition=none"),
    "no_consistency": ("--config.planner.model.overrides.frame_condition=first_only",
                       "--config.tsr.model.overrides.frame_condition=first_only"),
    "no_hierarchy": ("--config.eval.use_tsr=False", "--config.planner.video.num_frames=20",
                     "--config.planner.video.stride=4"),
    "unipi": (),
}
# Paper Table 2 (task completion %, no s.e. given): the three held-out CLIPort tasks.
PAPER_TABLE2 = {
    "state_bc": ("State + Transformer BC", 9.8, 21.7, 1.3),
    "image_bc": ("Image + Transformer BC", 5.3, 5.7, 7.8),
    "image_tt": ("Image + TT", 4.9, 19.8, 2.3),
    "diffuser": ("Diffuser", 14.8, 15.9, 10.5),
    "unipi": ("UniPi", 51.6, 75.5, 45.7),
}
TABLES = {1: tuple(PAPER_TABLE1), 2: tuple(PAPER_TABLE2), 3: tuple(PAPER_TABLE3)}
ROW_JSON = "row.json"
# Relative accelerator memory of the baseline rows' training programs at the gpu sizes (the
# CPU compiler's temporaries: the diffuser's U-Net over 20 frames at batch 64 63.7 GB, the
# image transformers at batch 128 10.8 GB; the planner's step, 31.9 GB there, ran in 26 GB
# of an H100), for the rows trained at once (--parallel)
ROW_MEMORY_SHARES = {"diffuser": 5.0, "image_bc": 1.0, "image_tt": 1.0, "state_bc": 0.4}


def parse_rows(table, rows):
  """The rows to run ("" for all), checked against the table's rows."""
  known = TABLES[table]
  picked = [r.strip() for r in rows.split(",") if r.strip()] if rows else list(known)
  bad = [r for r in picked if r not in known]
  if bad:
    raise ValueError(f"--rows {','.join(bad)}: not rows of table {table}; expected some of "
                     f"{list(known)}")
  return picked


def baseline_config(name, main, data_dir):
  """The training config of baseline `name` for main-job config `main` (a main job of tiny
  models, e.g. "quick", gets the tiny baselines, trained for as many updates as its IDM
  (transformers) or its planner (diffusion), on the same batch sizes)."""
  variant = "tiny" if main.planner.model.name == "tiny" else "gpu"
  c = cli.parse_config([f"--config={BASELINES_PY}:{name},{variant}"])
  c.data.dir = data_dir
  c.text.max_len, c.text.vocab_size = main.planner.text.max_len, main.planner.text.vocab_size
  if variant == "tiny":
    like = main.planner if name == "diffuser" else main.idm
    c.train.num_steps, c.train.batch_size = like.train.num_steps, like.train.batch_size
    c.data.holdout = like.data.holdout
  check_sizes(c)
  return c


def _row_settings(table, row, config_name, main, extra):
  return {"table": table, "row": row, "config": config_name,
          "eval": json.loads(main.eval.to_json()), **extra}


def _recorded(row_dir, settings):
  """The row `row_dir` holds for `settings` (finished, or evaluated where the time budget
  paused it: "paused" names how far), else None."""
  path = os.path.join(row_dir, ROW_JSON)
  if not os.path.exists(path):
    return None
  with open(path) as f:
    done = json.load(f)
  return done if done.get("settings") == settings else None


def _finished(row_dir, settings):
  done = _recorded(row_dir, settings)
  return None if done is None or done.get("paused") else done


def _check_row_dir(row_dir, settings):
  """ValueError when `row_dir` holds a row of other settings (before anything compiles)."""
  path = os.path.join(row_dir, ROW_JSON)
  if os.path.exists(path):
    with open(path) as f:
      old = json.load(f).get("settings", {})
    keys = ("table", "row", "config")
    if any(old.get(k) != settings[k] for k in keys):
      raise ValueError(f"{row_dir} holds row {old.get('row')!r} of table {old.get('table')} "
                       f"(config {old.get('config')!r}), not row {settings['row']!r} of table "
                       f"{settings['table']} (config {settings['config']!r}); use another "
                       "--workdir")


def _evaluate_row(row_dir, main, policy, data_dir=None, out_name=None):
  """The harness on a row's trained policy: seen/novel (Tables 1, 3) or, with the config's
  `eval.tasks`, one cell per task (Table 2). Returns (results, row fields)."""
  options, args = reproduce.eval_setup(main)
  args["policy"] = policy
  dirs = {workdir_lib.DATA: data_dir} if data_dir else None
  out_dir = os.path.join(row_dir, out_name or f"eval_{policy}")
  if reproduce.eval_tasks(main):
    results = policies.evaluate_tasks(row_dir, options, tasks=reproduce.eval_tasks(main),
                                      max_videos=main.eval.videos, dirs=dirs, out_dir=out_dir,
                                      **args)
    return results, {"tasks": {t: r["success"] for t, r in results["tasks"].items()}}
  results = policies.evaluate_workdir(row_dir, options, max_videos=main.eval.videos, dirs=dirs,
                                      out_dir=out_dir, **args)
  return results, {"table": results["table"]}


def _baseline_row(workdir, name, config_name, main, data_dir, table):
  """(row dir, training config, settings) of baseline row `name`."""
  row_dir = os.path.join(workdir, f"table{table}", name)
  config = baseline_config(name, main, data_dir)
  settings = _row_settings(table, name, config_name, main,
                           {"train": json.loads(config.to_json())})
  return row_dir, config, settings


def run_baseline_row(workdir, name, config_name, main, data_dir, time_budget=0.0, table=1,
                     evaluate_paused=False):
  """Trains and evaluates baseline `name` in WORKDIR/table<table>/<name>; returns its row dict
  (None when the time budget paused it, unless `evaluate_paused`: then the row of the policy
  it reached, marked "paused", which a rerun continues)."""
  row_dir, config, settings = _baseline_row(workdir, name, config_name, main, data_dir, table)
  _check_row_dir(row_dir, settings)
  done = _finished(row_dir, settings)
  if done:
    return done
  t0 = time.time()
  deadline = t0 + time_budget - main.eval_reserve_s if time_budget > 0 else None
  policy_dir = os.path.join(row_dir, workdir_lib.POLICY)
  state = train_and_evaluate(config, policy_dir, deadline=deadline)
  steps = int(state.step)
  paused = None
  if steps < int(config.train.num_steps):
    paused = f"{steps}/{config.train.num_steps} updates"
    print(f"[tables] {name}: paused at {paused} (time budget); rerun to continue"
          + ("; evaluated as it is" if evaluate_paused else ""), flush=True)
    if not evaluate_paused:
      return None
  _, fields = _evaluate_row(row_dir, main, "baseline", data_dir, "eval_baseline")
  row = {"settings": settings, **fields, "updates": steps, **({"paused": paused} if paused else {}),
         "seconds": time.time() - t0, "results": os.path.join(row_dir, "eval_baseline")}
  atomic.write_json(os.path.join(row_dir, ROW_JSON), row, allow_nan=False)
  return row


def _main_job_row(workdir, table, name, config_name, overrides):
  """(row dir, the row's overrides, settings) of main-job row `name`."""
  overrides = tuple(overrides) + ABLATIONS[name]
  main = reproduce.load_config(config_name, overrides)
  settings = _row_settings(table, name, config_name, main, {"overrides": list(overrides)})
  return os.path.join(workdir, f"table{table}", name), overrides, settings


def run_main_job_row(workdir, table, name, config_name, time_budget=0.0, unipi=None,
                     overrides=(), evaluate_paused=False):
  """A main-job row (an ablation, or UniPi): `unipi`'s finished report when given for the
  UniPi row, else a main job with the row's overrides in WORKDIR/table<N>/<name> (with
  `evaluate_paused`, evaluated where the time budget paused it, marked "paused")."""
  if name == "unipi" and unipi:
    path = os.path.join(unipi, reproduce.REPORT_JSON)
    if not os.path.exists(path):
      raise FileNotFoundError(f"--unipi {unipi}: no {reproduce.REPORT_JSON} (run the main job "
                              "there first)")
    with open(path) as f:
      report = json.load(f)
    # the run itself or its continuations (gpu_long, gpu_more: the same data, models and
    # evaluation, more updates), evaluated on the same fresh scenes as the rows
    if report.get("config_name") not in (config_name, f"{config_name}_long",
                                         f"{config_name}_more"):
      raise ValueError(f"--unipi {unipi} holds a main job of config "
                       f"{report.get('config_name')!r}, not {config_name!r}")
    want = reproduce.load_config(config_name, overrides).eval
    got = report.get("config", {}).get("eval", {})
    for key in ("seed", "episodes", "batch"):
      if got.get(key) != want[key]:
        raise ValueError(f"--unipi {unipi} was evaluated with eval.{key}={got.get(key)!r}; the "
                         f"rows of config {config_name!r} use {want[key]!r} (the same fresh "
                         "scenes are needed)")
    return dict(_report_fields(report), source=path)   # "paused": where its budget stopped it
  row_dir, overrides, settings = _main_job_row(workdir, table, name, config_name, overrides)
  _check_row_dir(row_dir, settings)
  done = _finished(row_dir, settings)
  if done:
    return done
  t0 = time.time()
  report = reproduce.run(row_dir, config_name, overrides, time_budget=time_budget,
                        evaluate_paused=evaluate_paused)   # a paused row resumes next command
  if report is None:
    return None
  with open(os.path.join(row_dir, reproduce.REPORT_JSON)) as f:
    report = json.load(f)
  row = {"settings": settings, **_report_fields(report), "seconds": time.time() - t0}
  atomic.write_json(os.path.join(row_dir, ROW_JSON), row, allow_nan=False)
  return row


def recorded_row(workdir, table, name, config_name, main, data_dir, unipi=None, overrides=()):
  """Row `name` as its workdir holds it, training and evaluating nothing (None where it is
  not recorded for these settings). A main-job row's fields are read again from its
  report.json (a paused row as evaluated where it stopped)."""
  if name == "unipi" and unipi:
    return run_main_job_row(workdir, table, name, config_name, unipi=unipi, overrides=overrides)
  if table in (1, 2) and name != "unipi":
    row_dir, _, settings = _baseline_row(workdir, name, config_name, main, data_dir, table)
    _check_row_dir(row_dir, settings)
    return _recorded(row_dir, settings)
  row_dir, _, settings = _main_job_row(workdir, table, name, config_name, overrides)
  _check_row_dir(row_dir, settings)
  done = _recorded(row_dir, settings)
  report_path = os.path.join(row_dir, reproduce.REPORT_JSON)
  if done and os.path.exists(report_path):
    with open(report_path) as f:
      fields = _report_fields(json.load(f))
    done = {**{k: v for k, v in done.items() if k != "paused"}, **fields}
  return done


def _report_fields(report):
  """A main job's report.json -> the row's results: {"table"} or, multi-task, {"tasks"};
  "updates" (each trained model's updates), "device" (the accelerator that evaluated it,
  where the report names it), and "paused" (the models' updates of their budgets) when the
  time budget stopped any of them."""
  res = report["results"]
  stages = {k: v for k, v in report.get("stages", {}).items() if isinstance(v, dict)}
  paused = ", ".join(f"{k} {v.get('steps')}/{v.get('num_steps')}" for k, v in stages.items()
                     if not v.get("complete", True))
  updates = {k: int(v["steps"]) for k, v in stages.items() if "steps" in v and "num_steps" in v}
  out = {"paused": paused} if paused else {}
  out.update({"updates": updates} if updates else {})
  out.update({"device": report["device"]} if report.get("device") else {})
  if "tasks" in res:
    return {"tasks": {t: r["success"] for t, r in res["tasks"].items()}, **out}
  return {"table": res["table"], **out}


def _task_cell(row, task):
  cell = ((row or {}).get("tasks") or {}).get(task) or {}
  return cell if cell.get("mean") is not None else None


def _cell(table, split, kind):
  cell = (table or {}).get(split, {}).get(kind) or {}
  return cell if cell.get("mean") is not None else None


def _fmt(cell):
  return f"{cell['mean']:.1f} +- {cell['stderr']:.1f} (n={cell['episodes']})" if cell else "-"


def _model_updates(row, model="planner"):
  """A main-job row's updates of `model` (None where not recorded)."""
  updates = (row or {}).get("updates")
  return updates.get(model) if isinstance(updates, dict) else None


def _updates(row, model="planner"):
  """A main-job row's updates of `model` as a table cell ("-" where not recorded)."""
  n = _model_updates(row, model)
  return "-" if n is None else str(n)


def _paused(row):
  """A row's label suffix: how far training got where the time budget paused it."""
  return f" (paused at {row['paused']})" if row and row.get("paused") else ""


def table2_markdown(rows, tasks):
  """Markdown of Table 2: a paper line and an ours line per row, one column per test task
  (the paper's number where the task is one of its three, else "-")."""
  labels = [suites.TASK_LABELS.get(t, t) for t in tasks]
  lines = ["| model | " + " | ".join(f"{l} (`{t}`)" if l != t else t
                                     for l, t in zip(labels, tasks)) + " |",
           "|---" * (len(tasks) + 1) + "|"]
  for name, row in rows.items():
    label, *paper = PAPER_TABLE2[name]
    paper_of = dict(zip(suites.CLIPORT_TEST, paper))
    lines.append(f"| {label}, paper | " + " | ".join(
        f"{paper_of[t]:.1f}" if t in paper_of else "-" for t in tasks) + " |")
    lines.append(f"| {label}, ours{_paused(row)} | "
                 + " | ".join(_fmt(_task_cell(row, t)) for t in tasks)
                 + " |")
  return "\n".join(lines)


def table_markdown(table, rows):
  """Markdown of our rows ({name: row or None}) beside the paper's (Tables 1 and 3)."""
  if table == 1:
    head = "| model | " + " | ".join(f"{k.capitalize()} {s}" for s, k in CELLS) + " |"
    lines = [head, "|---" * (len(CELLS) + 1) + "|"]
    for name, row in rows.items():
      label, *paper = PAPER_TABLE1[name]
      lines.append(f"| {label}, paper | " + " | ".join(f"{m:.1f} +- {e:.1f}" for m, e in paper)
                   + " |")
      ours = [_cell(row and row["table"], s, k) for s, k in CELLS]
      lines.append(f"| {label}, ours{_paused(row)} | " + " | ".join(_fmt(c) for c in ours) + " |")
    return "\n".join(lines)
  cards = any((row or {}).get("device") for row in rows.values())   # reports since 2026-12-24
  lines = ["| row | Place seen, paper | Place seen, ours | Relation seen, paper | "
           "Relation seen, ours | planner updates |" + (" card |" if cards else ""),
           "|---" * (7 if cards else 6) + "|"]
  for name, row in rows.items():
    label, place, rel = PAPER_TABLE3[name]
    t = row and row["table"]
    lines.append(f"| {label}{_paused(row)} | {place:.1f} | {_fmt(_cell(t, 'seen', 'place'))} | "
                 f"{rel:.1f} | {_fmt(_cell(t, 'seen', 'relation'))} | {_updates(row)} |"
                 + (f" {(row or {}).get('device') or '-'} |" if cards else ""))
  return "\n".join(lines + _unequal_training(rows))


# Table 3's rows whose planners cost the same per update (no_hierarchy's 20-frame planner: twice)
SAME_PLANNER = ("no_frame_condition", "no_consistency", "unipi")


def _unequal_training(rows, tolerance=0.1):
  """Note lines where Table 3's rows were not trained alike: rows of the same planner whose
  planner updates differ by more than `tolerance`, or rows evaluated on different cards."""
  notes = []
  done = {n: _model_updates(rows.get(n)) for n in SAME_PLANNER}
  done = {n: k for n, k in done.items() if k is not None}
  if done and max(done.values()) > (1 + tolerance) * min(done.values()):
    notes.append("rows of the same planner made different numbers of planner updates ("
                 + ", ".join(f"{n} {k}" for n, k in done.items()) + "): they are not "
                 "compared at equal training")
  cards = {n: r["device"] for n, r in rows.items() if r and r.get("device")}
  if len(set(cards.values())) > 1:
    notes.append("the rows ran on different cards ("
                 + ", ".join(f"{n} {d}" for n, d in cards.items()) + ")")
  return ["", *(f"Note: {n}." for n in notes)] if notes else []


def paper_cells(table, name, tasks=()):
  """The paper's numbers of row `name` as fractions, one per cell of the chart (None where the
  paper has none: a Table 2 task that is not one of its three)."""
  if table == 1:
    return [mean / 100 for mean, _ in PAPER_TABLE1[name][1:]]
  if table == 3:
    return [v / 100 for v in PAPER_TABLE3[name][1:]]
  paper_of = dict(zip(suites.CLIPORT_TEST, PAPER_TABLE2[name][1:]))
  return [paper_of[t] / 100 if t in paper_of else None for t in tasks]


def write_table(workdir, table, rows, tasks=()):
  """WORKDIR/table<N>.md, .json and .png from the rows ({name: row dict or None}); Table 2's
  columns are `tasks`."""
  colours = ("blue", "orange", "green", "red", "purple", "brown")
  if table == 2:
    md = table2_markdown(rows, tasks)
    groups = {name: [(_task_cell(row, t)["mean"] / 100 if _task_cell(row, t) else None)
                     for t in tasks] for name, row in rows.items()}
    legend = ", ".join(f"{suites.TASK_LABELS.get(t, t)} ({c})" for t, c in zip(tasks, colours))
  else:
    md = table_markdown(table, rows)
    cells = CELLS if table == 1 else CELLS[:2]
    groups = {name: [(_cell(row["table"], s, k)["mean"] / 100 if row and _cell(row["table"], s, k)
                      else None) for s, k in cells] for name, row in rows.items()}
    legend = ", ".join(f"{k} {s} ({c})" for (s, k), c in zip(cells, colours))
  png = f"table{table}.png"
  names = ([suites.TASK_LABELS.get(t, t) for t in tasks] if table == 2
           else [f"{k} {s}" for s, k in (CELLS if table == 1 else CELLS[:2])])
  charts.write_grouped_bar_chart(os.path.join(workdir, png), groups, labels=True, legend=names,
                                 marks={name: paper_cells(table, name, tasks) for name in rows})
  text = (f"# Table {table}: task completion (%, mean +- s.e.)\n\n{md}\n\n"
          f"![one group of bars per row, in table order]({png})\n\nBars: {legend}; a grey stub "
          "is a row not run yet, a black tick the paper's number.\n")
  atomic.write_bytes(os.path.join(workdir, f"table{table}.md"), text.encode())
  atomic.write_json(os.path.join(workdir, f"table{table}.json"),
                    {name: row for name, row in rows.items()}, allow_nan=False)
  return os.path.join(workdir, f"table{table}.md")


def run_baseline_rows_at_once(workdir, table, names, config_name, main, data_dir,
                              time_budget=0.0, overrides=(), memory_total=0.95,
                              evaluate_paused=False):
  """Baseline rows `names` trained and evaluated at once, each in a child process
  (`python -m experiments.tables --rows NAME`, logging to WORKDIR/table<N>/NAME.log) on the
  one accelerator: one row compiles while another trains, and the small transformers leave
  most of the card to the others. Each child allocates memory on demand, capped at its
  ROW_MEMORY_SHARES part of `memory_total` (unless XLA_PYTHON_CLIENT_MEM_FRACTION is set), and uses
  this process's persistent compilation cache (none when this process has none). Finished
  rows start no process. Returns ({name: row dict, or None for a row the budget paused or
  whose process failed}, [the logs of the failed processes])."""
  rows = {}
  for name in names:
    row_dir, _, settings = _baseline_row(workdir, name, config_name, main, data_dir, table)
    _check_row_dir(row_dir, settings)
    rows[name] = (row_dir, settings)
  todo = [name for name, (row_dir, settings) in rows.items() if not _finished(row_dir, settings)]
  fractions = ({} if "XLA_PYTHON_CLIENT_MEM_FRACTION" in os.environ
               else reproduce.memory_fractions(todo, memory_total, ROW_MEMORY_SHARES))
  procs, failed = {}, []
  previous = reproduce.terminate_on_sigterm()
  try:
    for name in todo:
      os.makedirs(os.path.join(workdir, f"table{table}"), exist_ok=True)
      log = open(os.path.join(workdir, f"table{table}", f"{name}.log"), "w")
      row_env, cache = reproduce.child_env(fractions.get(name))
      cmd = [sys.executable, "-m", "experiments.tables", "--table", str(table), "--workdir",
             workdir, "--config", config_name, "--rows", name, "--data", data_dir,
             "--time_budget", repr(float(time_budget)),
             *(["--evaluate_paused"] if evaluate_paused else []),
             *([] if cache else ["--no_compile_cache"]), *overrides]
      procs[name] = (subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=row_env,
                                      preexec_fn=reproduce.die_with_parent), log)
      print(f"[tables] table {table}, row {name}: process {procs[name][0].pid}, log {log.name}",
            flush=True)
    for name, (proc, log) in procs.items():
      code = proc.wait()
      log.close()
      print(f"[tables] table {table}, row {name}: process exited with {code}", flush=True)
      if code:
        failed.append(log.name)
  finally:
    reproduce.stop_processes([p for p, _ in procs.values()])
    if previous is not None:
      signal.signal(signal.SIGTERM, previous)
  read = _recorded if evaluate_paused else _finished
  return {name: read(row_dir, settings) for name, (row_dir, settings) in rows.items()}, failed


def _check_baseline_budget(picked, time_budget, reserve, evaluate_paused):
  """A baseline row trains until its start + `time_budget` - `reserve` (eval_reserve_s): a
  budget within the reserve trains nothing. Without `evaluate_paused` such a command would do
  nothing at all (ValueError); with it, it evaluates the rows where they are (a warning)."""
  baselines = [n for n in picked if n != "unipi"]
  if not baselines or not 0 < time_budget <= reserve:
    return
  what = (f"--time_budget {time_budget:g} is within eval_reserve_s={reserve:g}: the baseline "
          f"rows {baselines} stop training at their start")
  if not evaluate_paused:
    raise ValueError(f"{what} and are left paused, unevaluated; expected a budget above the "
                     "reserve (or a smaller --config.eval_reserve_s), or --evaluate_paused to "
                     "evaluate them where they are")
  print(f"[tables] {what}; --evaluate_paused evaluates them where they are", flush=True)


def run(workdir, table, config_name="quick", rows="", unipi=None, data=None, time_budget=0.0,
        overrides=(), parallel=False, evaluate_paused=False, report_only=False):
  """Runs the missing rows of `table` into `workdir`; returns the table's markdown path.

  `overrides` (`--config.KEY=VALUE` of the main-job config) apply to every row. With
  `parallel`, the baseline rows train at once in processes of their own
  (`run_baseline_rows_at_once`), then the main-job rows run one after another; when a row's
  process fails, the table is written with the other rows, then RuntimeError names its log.
  With `evaluate_paused`, a row the time budget paused is evaluated where it is (marked
  "paused" in the table); a rerun continues its training and evaluates it again."""
  if table not in TABLES:
    raise ValueError(f"--table {table}; expected one of {sorted(TABLES)}")
  if time_budget < 0:
    raise ValueError(f"--time_budget={time_budget}; expected seconds >= 0")
  picked = parse_rows(table, rows)
  main = reproduce.load_config(config_name, overrides)
  if (table == 2) != bool(reproduce.eval_tasks(main)):
    raise ValueError(f"--table {table} with --config {config_name} (eval.tasks="
                     f"{reproduce.eval_tasks(main)!r}): Table 2 needs a multi-task config "
                     "(cliport_quick, cliport_gpu: env a suite, eval.tasks the test tasks), "
                     "Tables 1 and 3 a single-task one")
  tasks = ()
  if table == 2:
    reproduce.check_config(main)          # unregistered tasks fail here, naming them
    tasks = suites.resolve(reproduce.eval_tasks(main))
  if unipi and not os.path.isdir(unipi):
    raise ValueError(f"--unipi {unipi!r} is not a directory")
  if table in (1, 2):
    for name in picked:
      if name != "unipi":
        baseline_config(name, main, "")   # bad sizes fail here, before any data or compile
    _check_baseline_budget(picked, time_budget, main.eval_reserve_s, evaluate_paused)
  os.makedirs(workdir, exist_ok=True)
  data_dir = data or os.path.join(workdir, workdir_lib.DATA)
  if report_only:
    out = {name: recorded_row(workdir, table, name, config_name, main, data_dir, unipi, overrides)
           for name in picked}
    path = write_table(workdir, table, out, tasks)
    with open(path) as f:
      print(f.read())
    return path
  if table in (1, 2) and not data and any(n != "unipi" for n in picked):
    reproduce.stage_data(main, workdir)   # resumes / finds the dataset complete
  out, failed = {}, []
  at_once = [n for n in picked if table in (1, 2) and n != "unipi"] if parallel else []
  if at_once:
    rows_at_once, failed = run_baseline_rows_at_once(
        workdir, table, at_once, config_name, main, data_dir, time_budget, overrides,
        evaluate_paused=evaluate_paused)
    out.update(rows_at_once)
  for name in picked:
    if name in out:
      continue
    print(f"[tables] table {table}, row {name} ...", flush=True)
    if table in (1, 2) and name != "unipi":
      out[name] = run_baseline_row(workdir, name, config_name, main, data_dir, time_budget,
                                   table=table, evaluate_paused=evaluate_paused)
    else:
      out[name] = run_main_job_row(workdir, table, name, config_name, time_budget, unipi,
                                   overrides, evaluate_paused=evaluate_paused)
  path = write_table(workdir, table, {name: out[name] for name in picked}, tasks)
  with open(path) as f:
    print(f.read())
  if failed:   # the table holds the rows that finished; a rerun retries the others
    raise RuntimeError(f"table {table}: row process(es) failed; see {', '.join(failed)}")
  return path


def main(argv=None):
  p = argparse.ArgumentParser(prog="python -m experiments.tables", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--table", type=int, required=True, choices=sorted(TABLES))
  p.add_argument("--workdir", required=True)
  p.add_argument("--config", default="quick", help="the main-job config the rows follow")
  p.add_argument("--rows", default="", help="comma-separated rows (default: all)")
  p.add_argument("--unipi", default=None, help="a finished main job of the same config (UniPi row)")
  p.add_argument("--data", default=None, help="the baselines' dataset (default: WORKDIR/data)")
  p.add_argument("--time_budget", type=float, default=0.0, metavar="SECONDS",
                 help="per row: stop training in time to evaluate; rerun to continue")
  p.add_argument("--evaluate_paused", action="store_true",
                 help="evaluate a row the time budget paused where it is (marked paused; a "
                      "rerun continues it)")
  p.add_argument("--parallel", action="store_true",
                 help="train and evaluate the baseline rows at once, a process each, on the "
                      "one accelerator (logs: WORKDIR/table<N>/<row>.log)")
  p.add_argument("--report_only", action="store_true",
                 help="train and evaluate nothing: write the table from the rows WORKDIR holds "
                      "(a row run elsewhere counts once its files are unpacked there)")
  p.add_argument("--no_compile_cache", action="store_true",
                 help="do not keep XLA compilations in WORKDIR/.jax_cache (shared by the rows: "
                      "programs two rows have in common compile once)")
  a, rest = p.parse_known_args(sys.argv[1:] if argv is None else argv)
  bad = [r for r in rest if not r.startswith("--config.")]
  if bad:
    p.error(f"unrecognized arguments: {' '.join(bad)}")
  if a.report_only and (a.time_budget or a.parallel or a.evaluate_paused):
    p.error("--report_only trains nothing: --time_budget, --parallel and --evaluate_paused do "
            "not apply")
  if not a.no_compile_cache and not a.report_only:
    cli.use_compile_cache(os.path.join(a.workdir, cli.WORKDIR_CACHE))
  return run(a.workdir, a.table, a.config, a.rows, a.unipi, a.data, a.time_budget, rest,
             parallel=a.parallel, evaluate_paused=a.evaluate_paused, report_only=a.report_only)


if __name__ == "__main__":
  cli.run_main(main, prog="experiments.tables")
