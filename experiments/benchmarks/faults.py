"""Reliability: fault scenarios on tiny configs, each with what must happen and what did.

CPU:  python -m experiments.benchmark faults [--workdir DIR] [--keep]

Generates a tiny paint_place dataset (24x32, 8 episodes, 2 per shard) and
trains the tiny inverse dynamics on it, through the command-line tools in
subprocesses (kill -9 scenarios, CLI errors) and the library in this process.
Every row says the scenario, the expected behaviour, the observed one, whether
it passed and whether any data was lost (a user's file, a finished run, a
checkpoint or a shard that should have survived). Takes a few minutes on a
2-core CPU, mostly compiles.
"""
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
IDM = os.path.join(REPO, "experiments", "configs", "idm.py")


def add_args(p):
  p.add_argument("--workdir", default=None, help="scratch directory (default: a temporary one)")
  p.add_argument("--keep", action="store_true", help="keep the scratch directory")
  p.add_argument("--train_steps", type=int, default=300, help="steps of the kill -9 training run")


class Env:
  """Scratch paths and the subprocess environment (shared persistent compile cache)."""

  def __init__(self, root):
    self.root = root
    self.env = dict(os.environ, JAX_PLATFORMS="cpu",
                    JAX_COMPILATION_CACHE_DIR=os.path.join(root, "jax_cache"),
                    JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1")

  def path(self, *p):
    return os.path.join(self.root, *p)

  def popen(self, module, *args):
    return subprocess.Popen([sys.executable, "-m", module, *args], cwd=REPO, env=self.env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

  def run(self, module, *args, timeout=900):
    return subprocess.run([sys.executable, "-m", module, *args], cwd=REPO, env=self.env,
                          capture_output=True, text=True, timeout=timeout, check=False)


def _gen_args(e, out, seed=0, extra=()):
  return ["--task", "paint_place", "--split", "seen", "--episodes", "8", "--episodes_per_shard",
          "2", "--batch", "2", "--resolution", "24x32", "--seed", str(seed), "--out", out,
          "--no_progress", *extra]


def _train_args(e, work, data, steps, extra=()):
  return [f"--config={IDM}:tiny", f"--workdir={work}", f"--config.data.dir={data}",
          "--config.mesh.num_devices=1", "--config.train.tensorboard=False",
          f"--config.train.num_steps={steps}", "--config.train.checkpoint_every=50",
          "--config.train.log_every=50", "--config.train.batch_size=8", *extra]


def _shard_hashes(d):
  return {n: hashlib.sha256(open(os.path.join(d, n), "rb").read()).hexdigest()
          for n in sorted(os.listdir(d)) if n.startswith("shard-")}


def _error_line(out):
  lines = [l for l in out.stderr.splitlines() if "error:" in l]
  return lines[-1] if lines else out.stderr.strip().splitlines()[-1:] or [""]


def _short(text, n=110):
  text = " ".join(str(text).split())
  return text if len(text) <= n else text[:n - 3] + "..."


def _tree(d):
  """{relative path: sha256} of every file under d (what "nothing lost" compares)."""
  out = {}
  for root, _, files in os.walk(d):
    for f in files:
      p = os.path.join(root, f)
      out[os.path.relpath(p, d)] = hashlib.sha256(open(p, "rb").read()).hexdigest()
  return out


def _kill_when(proc, ready, timeout_s=600):
  """kill -9 `proc` once `ready()` holds; returns whether it was still running then."""
  t0 = time.time()
  while not ready():
    if proc.poll() is not None or time.time() - t0 > timeout_s:
      return False
    time.sleep(0.05)
  alive = proc.poll() is None
  proc.send_signal(signal.SIGKILL)
  proc.wait()
  return alive


def scenario_gen_kill(e):
  ref, cut = e.path("data_ref"), e.path("data")
  out = e.run("experiments.generate_data", *_gen_args(e, ref))
  if out.returncode:
    raise RuntimeError(out.stderr[-2000:])
  proc = e.popen("experiments.generate_data", *_gen_args(e, cut))
  killed = _kill_when(proc, lambda: os.path.exists(os.path.join(cut, "shard-00001.npz")))
  mid = sorted(n for n in os.listdir(cut) if n.startswith("shard-")) if killed else []
  out = e.run("experiments.generate_data", *_gen_args(e, cut))
  same = out.returncode == 0 and _shard_hashes(cut) == _shard_hashes(ref)
  return dict(scenario="kill -9 of generate_data mid-run, rerun",
              expected="resumes; shards sha256-identical to an uninterrupted run",
              observed=f"killed with {len(mid)} of 4 shards written; resumed: "
                       f"{'identical' if same else 'DIFFERENT'}",
              ok=killed and same, lost=not same)


def scenario_train_kill(e, steps):
  data, ref, cut = e.path("data"), e.path("idm_ref"), e.path("idm")
  out = e.run("experiments.train", *_train_args(e, ref, data, steps))
  if out.returncode:
    raise RuntimeError(out.stderr[-2000:])
  proc = e.popen("experiments.train", *_train_args(e, cut, data, steps))
  ck = os.path.join(cut, "checkpoints")
  killed = _kill_when(proc, lambda: os.path.isdir(ck) and any(
      n.isdigit() and int(n) >= 100 for n in os.listdir(ck)))
  at = sorted(int(n) for n in os.listdir(ck) if n.isdigit()) if killed else []
  out = e.run("experiments.train", *_train_args(e, cut, data, steps))
  from unipi_jax.eval import load_trained
  import jax
  import numpy as np
  same = False
  if out.returncode == 0:
    a, b = load_trained(ref, ema=False), load_trained(cut, ema=False)
    same = a.step == b.step == steps and all(
        np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params)))
  rows = [json.loads(l)["step"] for l in open(os.path.join(cut, "metrics.jsonl"))]
  dup = len(rows) != len(set(rows))
  return [dict(scenario="kill -9 of train mid-run, rerun",
               expected="resumes; final params bit-identical to an uninterrupted run",
               observed=f"killed with checkpoints {at}; resumed to {steps}: "
                        f"{'bit-identical' if same else 'DIFFERENT'}",
               ok=killed and same, lost=not same),
          dict(scenario="metrics.jsonl after that resume",
               expected="each step logged once",
               observed=f"steps {rows}" if not dup else f"DUPLICATES in {rows}",
               ok=not dup and rows == sorted(rows), lost=False)]


def scenario_overwrite_typo(e):
  work = e.path("idm_ref")
  before = _tree(work)
  out = e.run("experiments.train", *_train_args(e, work, e.path("dtaa"), 20), "--overwrite",
              "--config.optim.lr=0.5")
  kept = _tree(work) == before
  return dict(scenario="train --overwrite, typo in data.dir",
              expected="exit 2 naming the path; old run untouched",
              observed=f"exit {out.returncode}: {_short(_error_line(out))}; old run "
                       f"{'untouched' if kept else 'CHANGED'}",
              ok=out.returncode == 2 and "dtaa" in _error_line(out) and kept, lost=not kept)


def scenario_overwrite_foreign(e):
  d = e.path("thesis")
  os.makedirs(d, exist_ok=True)
  with open(os.path.join(d, "thesis.tex"), "w") as f:
    f.write("years of work")
  out = e.run("experiments.train", *_train_args(e, d, e.path("data"), 20), "--overwrite")
  kept = os.path.exists(os.path.join(d, "thesis.tex"))
  return dict(scenario="train --overwrite on a directory that is not a run",
              expected="exit 2, nothing deleted",
              observed=f"exit {out.returncode}: {_short(_error_line(out))}",
              ok=out.returncode == 2 and kept and "not a training run" in _error_line(out),
              lost=not kept)


def scenario_changed_config(e):
  from unipi_jax.training import checkpoint
  c = checkpoint.read_config(e.path("idm_ref"))
  c.optim.lr = 0.5
  try:
    checkpoint.check_workdir(e.path("idm_ref"), c)
    msg = "accepted"
  except checkpoint.WorkdirMismatchError as err:
    msg = str(err)
  out = e.run("experiments.train", *_train_args(e, e.path("idm_ref"), e.path("data"), 300),
              "--config.optim.lr=0.5")
  line = _error_line(out)
  ok = ("optim.lr" in msg and "--overwrite" not in msg and out.returncode == 2
        and "--overwrite" in line)
  return dict(scenario="changed config in a finished workdir",
              expected="refused naming the key; --overwrite offered by train only",
              observed=f"library: {'no flag named' if '--overwrite' not in msg else 'NAMES A FLAG'}"
                       f"; train CLI exit {out.returncode}, "
                       f"{'offers --overwrite' if '--overwrite' in line else 'no hint'}",
              ok=ok, lost=False)


def _timed_cli(e, scenario, expected, needle, module, *args):
  t = time.perf_counter()
  out = e.run(module, *args)
  dt = time.perf_counter() - t
  line = _error_line(out)
  one = sum("error:" in l for l in out.stderr.splitlines()) == 1 and "Traceback" not in out.stderr
  return dict(scenario=scenario, expected=expected,
              observed=f"exit {out.returncode} after {dt:.0f} s: {_short(line)}",
              ok=out.returncode == 2 and needle in line and one, lost=False)


def scenario_bad_inputs(e):
  return [
      _timed_cli(e, "train --config.train.batch_size=0", "exit 2 before any jit",
                 "train.batch_size=0", "experiments.train",
                 *_train_args(e, e.path("w_bs0"), e.path("data"), 20),
                 "--config.train.batch_size=0"),
      _timed_cli(e, "evaluate --splits seen,foo", "exit 2 before anything loads", "'foo'",
                 "experiments.evaluate", "--workdir", e.path("nowhere"), "--episodes", "1",
                 "--splits", "seen,foo"),
      _timed_cli(e, "reproduce --config.planner.train.nonsense=1", "exit 2 before the data stage",
                 "planner.train.nonsense", "experiments.reproduce", "--workdir",
                 e.path("repro"), "--config.planner.train.nonsense=1"),
      _timed_cli(e, "generate_data --task blocks", "exit 2 naming the task", "'blocks'",
                 "experiments.generate_data", *_gen_args(e, e.path("blocks"))[2:],
                 "--task", "blocks"),
  ]


def scenario_failed_start_retry(e):
  work = e.path("retry")
  bad = e.run("experiments.train", *_train_args(e, work, e.path("dtaa"), 10))
  good = e.run("experiments.train", *_train_args(e, work, e.path("data"), 10,
                                                 extra=("--config.optim.lr=0.002",)))
  return dict(scenario="failed start (bad data.dir), corrected retry",
              expected="the retry trains (no stale config.json blocks it)",
              observed=f"first exit {bad.returncode}, retry exit {good.returncode}",
              ok=bad.returncode == 2 and good.returncode == 0, lost=False)


def scenario_locks(e):
  from unipi_jax import locks
  work = e.path("idm_ref")
  holder = subprocess.Popen([sys.executable, "-c", (
      "import sys, time; from unipi_jax import locks; held = locks.DirLock(sys.argv[1]).acquire();"
      "print('held', flush=True); time.sleep(600)"), work], cwd=REPO, env=e.env,
      stdout=subprocess.PIPE, text=True)
  while holder.stdout.readline().strip() != "held":
    pass
  out = e.run("experiments.train", *_train_args(e, work, e.path("data"), 300))
  second = dict(scenario="second live writer of a workdir",
                expected="exit 2 naming the holder's pid",
                observed=f"exit {out.returncode}: {_short(_error_line(out))}",
                ok=out.returncode == 2 and f"pid {holder.pid}" in _error_line(out), lost=False)
  holder.kill()
  holder.wait()
  import io
  import contextlib
  err = io.StringIO()
  with contextlib.redirect_stderr(err):
    with locks.DirLock(work) as lock:
      took = lock.took_over
  stale = dict(scenario="stale lock (holder killed with -9)",
               expected="taken over with a message",
               observed=_short(err.getvalue().strip()) or "no message",
               ok=bool(took) and took.get("pid") == holder.pid, lost=False)
  return [second, stale]


def scenario_dataset_lock(e):
  from unipi_jax import locks
  d = e.path("data")
  before = _tree(d)
  with locks.DirLock(d, "dataset being written"):
    out = e.run("experiments.generate_data", *_gen_args(e, d))
  kept = _tree(d) == before
  return dict(scenario="second writer of a dataset (generate_data)",
              expected="exit 2 naming the holder's pid; dataset untouched",
              observed=f"exit {out.returncode}: {_short(_error_line(out))}",
              ok=out.returncode == 2 and f"pid {os.getpid()}" in _error_line(out) and kept,
              lost=not kept)


def scenario_reproduce_rerun(e):
  import contextlib
  import io
  from experiments import reproduce
  d = e.path("repro_done")
  os.makedirs(d, exist_ok=True)
  c = reproduce.get_config("quick")
  report = {"config_name": "quick", "config": json.loads(c.to_json()),
            "seconds": {"eval": 12.0, "total": 345.0}}
  with open(os.path.join(d, reproduce.REPORT_JSON), "w") as f:
    json.dump(report, f)
  with open(os.path.join(d, reproduce.REPORT_MD), "w") as f:
    f.write("table")
  before = _tree(d)
  out = io.StringIO()
  t = time.perf_counter()
  with contextlib.redirect_stdout(out):
    reproduce.run(d, "quick")
  dt = time.perf_counter() - t
  same = _tree(d) == before
  return dict(scenario="reproduce rerun after it completed",
              expected="no stage reruns; report and its timing unchanged",
              observed=f"returned in {dt:.1f} s; report {'unchanged' if same else 'REWRITTEN'}",
              ok=same and "already holds the finished run" in out.getvalue(), lost=not same)


def scenario_orphans(e):
  script = ("import subprocess, sys, time; from experiments import reproduce; "
            "ps = [subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'], "
            "preexec_fn=reproduce.die_with_parent) for _ in range(4)]; "
            "print('children', *[p.pid for p in ps], flush=True); time.sleep(600)")
  parent = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, env=e.env,
                            stdout=subprocess.PIPE, text=True)
  line = ""
  while not line.startswith("children"):
    line = parent.stdout.readline()
  pids = [int(p) for p in line.split()[1:]]
  parent.kill()
  parent.wait()
  t0 = time.time()
  while time.time() - t0 < 20 and not all(_gone(p) for p in pids):
    time.sleep(0.2)
  left = [p for p in pids if not _gone(p)]
  return dict(scenario="kill -9 of a parent of 4 processes started like reproduce's stages",
              expected="the stage processes die with it",
              observed=f"{4 - len(left)} of 4 gone within {time.time() - t0:.1f} s",
              ok=not left, lost=False)


def _stage_pids(workdir):
  """Pids of `reproduce --stage` processes of `workdir` (from /proc)."""
  out = []
  for pid in os.listdir("/proc"):
    if not pid.isdigit():
      continue
    try:
      with open(f"/proc/{pid}/cmdline", "rb") as f:
        argv = f.read().split(b"\0")
    except OSError:
      continue
    if b"--stage" in argv and workdir.encode() in argv and not _gone(int(pid)):
      out.append(int(pid))
  return out


def scenario_reproduce_kill(e):
  """The real main job with parallel_train, killed with -9 while its stage processes train."""
  w = e.path("repro_kill")
  parent = e.popen("experiments.reproduce", "--workdir", w, "--config.parallel_train=true",
                   "--config.planner.train.num_steps=100000")
  t0 = time.time()
  pids = []
  while time.time() - t0 < 900 and parent.poll() is None:
    pids = _stage_pids(w)
    if len(pids) >= 3 and os.path.exists(os.path.join(w, "planner.log")):
      break
    time.sleep(0.5)
  time.sleep(3)
  pids = _stage_pids(w)
  parent.send_signal(signal.SIGKILL)
  parent.wait()
  t1 = time.time()
  while time.time() - t1 < 20 and any(not _gone(p) for p in pids):
    time.sleep(0.2)
  left = [p for p in pids if not _gone(p)]
  for p in left:
    os.kill(p, signal.SIGKILL)
  return dict(scenario="kill -9 of reproduce (parallel_train) while its stages train",
              expected="its stage processes die with it",
              observed=f"{len(pids) - len(left)} of {len(pids)} stage processes gone "
                       f"{time.time() - t1:.1f} s after the kill",
              ok=len(pids) >= 3 and not left, lost=False)


def _gone(pid):
  try:
    with open(f"/proc/{pid}/status") as f:
      return "\nState:\tZ" in f.read()
  except FileNotFoundError:
    return True


def scenario_damaged_checkpoint(e, steps):
  import contextlib
  import io
  from unipi_jax.training import checkpoint, train_and_evaluate
  work = e.path("idm")
  latest = max(int(n) for n in os.listdir(os.path.join(work, "checkpoints")) if n.isdigit())
  for root, _, files in os.walk(os.path.join(work, "checkpoints", str(latest), "state")):
    for f in files:
      with open(os.path.join(root, f), "wb") as fh:
        fh.write(b"\0damaged")
  c = checkpoint.read_config(work)     # the run's own config (the step budget may grow)
  c.train.num_steps = steps + 50
  err = io.StringIO()
  try:
    with contextlib.redirect_stderr(err):
      state = train_and_evaluate(c, work)
    obs = f"resumed at the older step, trained to {int(state.step)}"
    ok = int(state.step) == steps + 50 and "does not restore, skipped" in err.getvalue()
  except Exception as x:  # reported in the table
    obs, ok = f"{type(x).__name__}: {_short(x, 80)}", False
  kept = os.listdir(os.path.join(work, "damaged_checkpoints")) if ok else []
  return dict(scenario=f"damaged latest checkpoint (step {latest})",
              expected="resume from the newest that restores; say which was skipped",
              observed=f"{obs}; step {latest} named and set aside ({len(kept)} kept)",
              ok=ok and len(kept) == 1, lost=False)


def scenario_dataset_identity(e):
  from unipi_jax.training import checkpoint, train_and_evaluate
  out = e.run("experiments.generate_data", *_gen_args(e, e.path("data"), seed=1,
                                                     extra=("--overwrite",)))
  c = checkpoint.read_config(e.path("idm"))
  c.train.num_steps = 10_000
  before = sorted(os.listdir(e.path("idm", "checkpoints")))
  try:
    train_and_evaluate(c, e.path("idm"))
    obs, ok = "resumed on the other dataset", False
  except ValueError as x:
    obs, ok = _short(x), "different dataset" in str(x)
  kept = sorted(os.listdir(e.path("idm", "checkpoints"))) == before
  return dict(scenario="resume after data.dir was regenerated with another seed",
              expected="refused: the dataset's fingerprint differs",
              observed=obs, ok=ok and out.returncode == 0 and kept, lost=not kept)


def scenario_nan_params(e):
  import jax
  import jax.numpy as jnp
  from unipi_jax.eval import trained as trained_lib
  from unipi_jax.training import checkpoint
  src, work = e.path("idm_ref"), e.path("idm_nan")
  shutil.copytree(src, work, ignore=shutil.ignore_patterns(".lock"))
  cfg = checkpoint.read_config(work)
  trained = trained_lib.load_trained(work, ema=False)
  # a checkpoint whose EMA parameters are NaN (what a diverged run leaves)
  from unipi_jax.training import loop
  run = loop.setup(cfg, work)
  state = jax.jit(run.init_fn)(jax.random.PRNGKey(0))
  state = state.replace(step=jnp.asarray(trained.step + 1, state.step.dtype),
                        ema_params=jax.tree.map(lambda x: jnp.full_like(x, jnp.nan),
                                                state.ema_params))
  m = checkpoint.make_manager(work, cfg)
  checkpoint.save(m, state, cfg, {"seed": cfg.seed})
  m.wait_until_finished()
  try:
    trained_lib.load_trained(work, frame_shape=(24, 32, 3))
    obs, ok = "loaded (a 0% table would follow)", False
  except trained_lib.NonFiniteParamsError as x:
    obs, ok = _short(x), True
  return dict(scenario="NaN planner/IDM parameters at evaluation",
              expected="an error naming the arrays, not a 0% table", observed=obs, ok=ok,
              lost=False)


def scenario_text_cond(e):
  from unipi_jax.text.tokenizer import Tokenizer
  from unipi_jax.eval import trained
  tok = Tokenizer.train(["put a red block in the box"] * 4, vocab_size=16, model_type="word")
  try:
    trained.check_instructions(tok, ["put a purple block in the box"], 16)
    obs, ok = "encoded with <unk>", False
  except ValueError as x:
    obs, ok = _short(x), "purple" in str(x)
  return dict(scenario="Trained.text_cond with an unknown word", expected="error naming the word",
              observed=obs, ok=ok, lost=False)


def scenario_user_tmp(e):
  d = e.path("data")
  with open(os.path.join(d, "notes.tmp-1"), "w") as f:
    f.write("mine")
  out = e.run("experiments.generate_data", *_gen_args(e, d))      # rerun of the finished one
  kept = os.path.exists(os.path.join(d, "notes.tmp-1"))
  return dict(scenario="a user's notes.tmp-1 in generate_data --out",
              expected="kept", observed=f"exit {out.returncode}; "
                                         f"{'kept' if kept else 'DELETED'}",
              ok=kept and out.returncode == 0, lost=not kept)


def main(args):
  root = args.workdir or tempfile.mkdtemp(prefix="unipi_faults_")
  os.makedirs(root, exist_ok=True)
  e = Env(root)
  import jax
  jax.config.update("jax_compilation_cache_dir", e.env["JAX_COMPILATION_CACHE_DIR"])
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
  rows = []

  def add(r):
    for row in (r if isinstance(r, list) else [r]):
      lost = row.pop("lost")
      row = dict(row, ok="yes" if row["ok"] else "NO")
      row["data lost"] = "yes" if lost else "no"
      rows.append(row)
      print(f"[faults] {row['scenario']}: {row['ok']} ({row['observed']})", flush=True)

  t0 = time.perf_counter()
  try:
    add(scenario_gen_kill(e))
    add(scenario_user_tmp(e))
    add(scenario_train_kill(e, args.train_steps))
    add(scenario_overwrite_typo(e))
    add(scenario_overwrite_foreign(e))
    add(scenario_changed_config(e))
    add(scenario_bad_inputs(e))
    add(scenario_failed_start_retry(e))
    add(scenario_locks(e))
    add(scenario_dataset_lock(e))
    add(scenario_orphans(e))
    add(scenario_reproduce_kill(e))
    add(scenario_reproduce_rerun(e))
    add(scenario_nan_params(e))
    add(scenario_text_cond(e))
    add(scenario_damaged_checkpoint(e, args.train_steps))
    add(scenario_dataset_identity(e))
  finally:
    if not args.keep and not args.workdir:
      shutil.rmtree(root, ignore_errors=True)
  print(f"[faults] {sum(r['ok'] == 'yes' for r in rows)} of {len(rows)} scenarios pass in "
        f"{time.perf_counter() - t0:.0f} s", flush=True)
  return [{k: r[k] for k in ("scenario", "expected", "observed", "ok", "data lost")} for r in rows]
