"""Mixed-task datasets: two tiny tasks (tests/conftest.py) through the CLI, per-task manifests,
the task name in every episode, resume, the training loader and tokenizer, clear errors."""
import json
import os

import numpy as np
import pytest

from experiments import generate_data
from experiments.configs import planner as planner_config
from unipi_jax.data import dataset, mixed, store
from unipi_jax.envs import registry, suites
from unipi_jax.eval.trained import check_instructions
from unipi_jax.training import inputs as inputs_lib

ARGS = ["--resolution", "12x16", "--batch", "3", "--episodes_per_shard", "2", "--no_progress"]


@pytest.fixture(scope="module")
def mixed_dir(tiny_tasks, tmp_path_factory):
  out = str(tmp_path_factory.mktemp("mixed") / "data")
  generate_data.main(["--task", "tiny_turn,tiny_spin", "--vocab_tasks", "tiny_turn_test",
                      "--episodes", "7", "--out", out, *ARGS])
  return out


def test_manifest_per_task_and_interleaved_shards(mixed_dir):
  m = store.load_manifest(mixed_dir)
  assert m["env"] == mixed.MIXED and m["complete"] and m["episodes"] == 7
  assert m["config"]["tasks"] == ["tiny_turn", "tiny_spin"]
  assert m["config"]["episodes_per_task"] == {"tiny_turn": 4, "tiny_spin": 3}
  for task, n in (("tiny_turn", 4), ("tiny_spin", 3)):
    t = m["tasks"][task]
    assert t["episodes"] == n and t["success_rate"] == 1.0 and t["split"] == "train"
    assert t["env_config"]["height"] == 12 and t["env_config"]["episode_length"] == 80
    sub = store.load_manifest(os.path.join(mixed_dir, "tasks", task))
    assert sub["complete"] and sub["episodes"] == n and sub["config"]["task"] == task
  # task 0's shard 0, task 1's shard 0, task 0's shard 1, task 1's shard 1
  assert [e["file"] for e in m["shards"]] == [
      "tasks/tiny_turn/shard-00000.npz", "tasks/tiny_spin/shard-00000.npz",
      "tasks/tiny_turn/shard-00001.npz", "tasks/tiny_spin/shard-00001.npz"]
  assert m["success_rate"] == 1.0
  assert "turn the arm left by 5 steps" in m["vocabulary"]     # from --vocab_tasks
  assert "spin the arm right by 1 steps" in m["vocabulary"]    # every goal of a task's split
  split = json.load(open(os.path.join(mixed_dir, store.SPLIT)))
  assert sorted(split["tasks"]) == ["tiny_spin", "tiny_turn"]


def test_every_episode_names_its_task_and_reads_like_one_dataset(mixed_dir):
  ds = dataset.DemoDataset.open(mixed_dir)
  assert ds.tasks == ["tiny_turn", "tiny_spin"]
  data = ds.load()
  assert list(data["task"]) == ["tiny_turn", "tiny_turn", "tiny_spin", "tiny_spin",
                                "tiny_turn", "tiny_turn", "tiny_spin"]
  assert data["frames"].shape == (7, 81, 12, 16, 3) and data["instruction"].dtype == "<U64"
  np.testing.assert_array_equal(data["episode"], [0, 1, 0, 1, 2, 3, 2])
  for task, text, goal in zip(data["task"], data["instruction"], data["goal"]):
    assert text == registry.make(task, height=12, width=16).instruction(goal)
  assert "task" not in dataset.numeric_keys(ds.specs)


def test_training_inputs_read_it_and_the_tokenizer_covers_every_task(mixed_dir, tmp_path):
  c = planner_config.get_config("tiny")
  c.data.dir, c.data.holdout = mixed_dir, 1
  inputs = inputs_lib.load_inputs(c, str(tmp_path))
  assert inputs.num_episodes == 6 and inputs.frame_shape == (12, 16, 3)
  assert {s.split()[0] for s in inputs.instructions} == {"turn", "spin"}
  # held-out test-task words come from the manifest's vocabulary, not from demos
  check_instructions(inputs.tokenizer, ["turn the arm left by 5 steps",
                                        "spin the arm right by 4 steps"], c.text.max_len)


def test_resume_keeps_shards_and_a_different_request_is_refused(mixed_dir):
  path = os.path.join(mixed_dir, "tasks", "tiny_spin", "shard-00001.npz")
  mtime = os.path.getmtime(path)
  summary = generate_data.main(["--task", "tiny_turn,tiny_spin", "--vocab_tasks",
                                "tiny_turn_test", "--episodes", "7", "--out", mixed_dir, *ARGS])
  assert os.path.getmtime(path) == mtime
  assert summary["episodes"] == 7 and summary["seconds"] > 0
  assert summary["episodes_per_s"] == pytest.approx(7 / summary["seconds"], rel=0.05, abs=0.1)
  with pytest.raises(ValueError, match="holds a different run"):
    generate_data.main(["--task", "tiny_turn,tiny_spin", "--episodes", "9", "--out", mixed_dir,
                        *ARGS])


def test_bad_task_lists_are_clear_errors_before_anything_runs(tiny_tasks, tmp_path):
  out = str(tmp_path / "d")
  with pytest.raises(ValueError, match=r"1 of 12 task\(s\) are not registered.*\['nope'\]"):
    generate_data.main(["--task", "cliport_train,nope", "--episodes", "24", "--out", out])
  assert suites.resolve("cliport_train") == suites.CLIPORT_TRAIN   # every suite task is registered
  with pytest.raises(ValueError, match=r"not registered environments: \['nope'\]"):
    generate_data.main(["--task", "tiny_turn,nope", "--episodes", "4", "--out", out])
  with pytest.raises(ValueError, match="unknown suite 'cliport'"):
    suites.lookup("cliport")
  with pytest.raises(ValueError, match=r"names \['tiny_turn'\] more than once"):
    suites.resolve("tiny_turn,tiny_turn")
  with pytest.raises(ValueError, match="no instructions.*'blocks'|'blocks'.*no instructions"):
    mixed.make_envs("tiny_turn,blocks", (12, 16))
  envs = {"tiny_turn": registry.make("tiny_turn", height=12, width=16),
          "tiny_spin": registry.make("tiny_spin", height=12, width=16, episode_length=40)}
  with pytest.raises(ValueError, match="leaves none for task"):
    mixed.write_mixed(envs, 1, out)
  with pytest.raises(ValueError, match=r"writers=-1; expected an int >= 0"):
    generate_data.main(["--task", "tiny_turn,tiny_spin", "--episodes", "4", "--out", out,
                        "--writers", "-1"])
  with pytest.raises(ValueError, match=r"--compile_processes -1; expected >= 0"):
    generate_data.main(["--task", "tiny_turn,tiny_spin", "--episodes", "4", "--out", out,
                        "--compile_processes", "-1"])
  assert not os.path.exists(out)
  with pytest.raises(ValueError, match=r"compile_processes=-2; expected an int >= 0"):
    mixed.write_mixed(envs, 4, out, compile_processes=-2)
  with pytest.raises(ValueError, match=r"--task_threads 0; expected >= 1"):
    generate_data.main(["--task", "tiny_turn,tiny_spin", "--episodes", "4", "--out", out,
                        "--task_threads", "0"])
  with pytest.raises(ValueError, match=r"task_threads=True; expected an int >= 1"):
    mixed.write_mixed(envs, 4, out, task_threads=True)
  assert not os.path.exists(out)
  assert mixed.task_episodes(200000, suites.CLIPORT_TRAIN)[suites.CLIPORT_TRAIN[0]] == 18182
  assert sum(mixed.task_episodes(200000, suites.CLIPORT_TRAIN).values()) == 200000


def test_tasks_of_different_episode_lengths_are_refused_before_a_compile(tiny_tasks, tmp_path,
                                                                         monkeypatch):
  monkeypatch.setattr(registry, "make", lambda name, **kw: registry.env_class(name)(
      registry.make_config(name, **kw, **({"episode_length": 40} if name == "tiny_spin" else {}))))
  with pytest.raises(ValueError, match="'tiny_spin' has episode_length=40"):
    mixed.make_envs("tiny_turn,tiny_spin", (12, 16))


@pytest.mark.slow
def test_paint_place_beside_another_task(tmp_path):
  """paint_place and a paint_place subclass of another name and config in one dataset."""
  from unipi_jax.envs.tasks.paint_place import PaintPlaceEnv
  from unipi_jax.envs.tasks.paint_place import language as L
  from unipi_jax.envs.tasks.paint_place.env import PaintPlaceConfig
  import dataclasses

  @dataclasses.dataclass(frozen=True)
  class TwoBowls(PaintPlaceConfig):
    num_blocks: int = 3
    num_bowls: int = 2
    split: str = "novel"

  class TwoBowlsEnv(PaintPlaceEnv):
    config_cls = TwoBowls

  from unipi_jax.data import generate
  registry.register("paint_place_two_bowls", TwoBowlsEnv)
  try:
    out = str(tmp_path / "pp")
    m = mixed.generate_mixed("paint_place,paint_place_two_bowls", 4, out, (24, 32), seed=4,
                             batch_size=2, episodes_per_shard=2, progress=False)
    data = dataset.DemoDataset.open(out).load()
    # a task registered here alone (a fresh interpreter lacks it) gets no compile process
    # (tests/data: test_a_cliport_task_compiles_in_a_process_and_loads_here has one that does)
    env = registry.make("paint_place_two_bowls", height=24, width=32)
    job = (env, env.config.episode_length, 2, env.demo_goals(0, np.arange(2)))
    assert generate._spawn_compiles({"paint_place_two_bowls": job}, 2) is None
  finally:
    registry._REGISTRY.pop("paint_place_two_bowls", None)
  assert m["tasks"]["paint_place"]["split"] == "seen"
  assert m["tasks"]["paint_place_two_bowls"]["env_config"]["num_bowls"] == 2
  assert m["success_rate"] == 1.0 and data["instruction"].dtype == "<U64"
  novel = {tuple(g) for g in L.make_split().novel}
  for task, goal, text in zip(data["task"], data["goal"], data["instruction"]):
    assert text == L.instruction_text(goal)
    assert (tuple(goal) in novel) == (task == "paint_place_two_bowls")


def test_preview_shows_the_first_episode_of_each_task(mixed_dir, tmp_path):
  path = generate_data.write_preview(mixed_dir, 5, str(tmp_path / "p.gif"))
  import imageio.v2 as imageio
  frames = imageio.mimread(path)
  # 2 tasks in one row of 2 tiles, 16 px wide at scale 3 with a 2 px white border each (the
  # GIF writer merges identical frames, so the frame count is not checked)
  assert frames[0].shape[1] == 2 * (16 * 3 + 4)
  assert frames[0].shape[0] == 12 * 3 + (11 * 4 + 4) + 4   # the tile, its 4-line caption, border


def test_tasks_with_goals_of_different_sizes_share_one_dataset(tiny_tasks, tmp_path):
  # turn: goals [d, n]; nod: [d, n, 7]; stored padded with -1 to 3 columns
  out = str(tmp_path / "data")
  generate_data.main(["--task", "tiny_turn,tiny_nod", "--episodes", "4", "--out", out, *ARGS])
  m = store.load_manifest(out)
  assert m["config"]["goal_width"] == 3
  assert {t: m["tasks"][t]["goal_size"] for t in m["tasks"]} == {"tiny_turn": 2, "tiny_nod": 3}
  data = dataset.DemoDataset.open(out).load()
  assert data["goal"].shape == (4, 3)
  for task, text, goal in zip(data["task"], data["instruction"], data["goal"]):
    size = m["tasks"][task]["goal_size"]
    if size == 2:
      assert goal[2] == -1
    assert text == registry.make(task, height=12, width=16).instruction(goal[:size])



@pytest.mark.slow
def test_the_programs_compiled_at_once_make_the_episodes_one_task_makes(mixed_dir, tmp_path):
  # the mixed dataset's tasks ran on programs compiled ahead of time, in threads; one task
  # alone runs its jitted program, and its shards are written without threads
  from unipi_jax.data import generate
  alone = str(tmp_path / "turn")
  generate.generate("tiny_turn", None, 4, alone, (12, 16), seed=0, batch_size=3,
                    episodes_per_shard=2, progress=False, writers=0)
  part = dataset.DemoDataset.open(os.path.join(mixed_dir, "tasks", "tiny_turn")).load()
  one = dataset.DemoDataset.open(alone).load()
  for k in ("frames", "actions", "qpos", "success", "episode"):
    np.testing.assert_array_equal(part[k], one[k])
  # a complete task needs no program; a task still to generate gets one of the batch's shape
  envs = mixed.make_envs("tiny_turn,tiny_spin", (12, 16))
  counts = mixed.task_episodes(7, list(envs))
  assert mixed.compile_tasks(envs, counts, mixed_dir, 0, None, 3) == ({}, 0.0)
  # every 4th frame to store: the program renders those only, the same as the dataset's strided
  fns, seconds = mixed.compile_tasks({"tiny_spin": envs["tiny_spin"]}, {"tiny_spin": 2},
                                     str(tmp_path / "fresh"), 0, None, 3, frame_stride=4)
  assert list(fns) == ["tiny_spin"] and seconds > 0
  import jax
  out = fns["tiny_spin"](jax.random.key(0), np.arange(2, dtype=np.int32),
                         envs["tiny_spin"].demo_goals(0, np.arange(2)))
  assert out["frames"].shape == (2, 21, 12, 16, 3)
  every = dataset.DemoDataset.open(os.path.join(mixed_dir, "tasks", "tiny_spin")).load()
  np.testing.assert_array_equal(out["frames"], every["frames"][:2, ::4])
  np.testing.assert_array_equal(out["qpos"], every["qpos"][:2, ::4])
  np.testing.assert_array_equal(out["actions"], every["actions"][:2])
  with pytest.raises(ValueError, match="frame_stride=3 must be >= 1 and divide episode_length=80"):
    mixed.compile_tasks({"tiny_spin": envs["tiny_spin"]}, {"tiny_spin": 2},
                        str(tmp_path / "fresh3"), 0, None, 3, frame_stride=3)


def test_predicted_episodes_are_what_training_reads(mixed_dir):
  # the mixed dataset as predicted before it exists (no simulation): the shapes and dtypes
  # the training inputs read, and the instructions in the order of the interleaved shards
  envs = mixed.make_envs("tiny_turn,tiny_spin", "12x16")
  got = mixed.predicted_episodes(envs, 7, 0, episodes_per_shard=2,
                                 extra_vocabulary=mixed.vocab_tasks_vocabulary("tiny_turn_test",
                                                                               "12x16"))
  assert got["vocabulary"] == store.load_manifest(mixed_dir)["vocabulary"]
  c = planner_config.get_config("tiny")
  c.data.dir = mixed_dir
  real, stride = inputs_lib.read_episodes(c)
  assert stride == 1
  assert list(got["instruction"]) == [str(s) for s in real["instruction"]]
  for k in ("frames", "actions"):
    assert (got[k].shape, got[k].dtype) == (real[k].shape, real[k].dtype), k
  assert got["frames"].base is not None and got["frames"].strides[0] == 0   # no memory held
  # one shard per task: task 0's episodes first; the instructions are each task's demo goals'
  one = mixed.predicted_episodes(envs, 7, 0)
  turn = [envs["tiny_turn"].instruction(g) for g in envs["tiny_turn"].demo_goals(0, np.arange(4))]
  assert list(one["instruction"][:4]) == turn and one["frames"].shape[0] == 7
  with pytest.raises(ValueError, match="episodes=1 leaves none for task"):
    mixed.predicted_episodes(envs, 1, 0)
  with pytest.raises(ValueError, match="episodes_per_shard=0"):
    mixed.predicted_episodes(envs, 7, 0, episodes_per_shard=0)


@pytest.mark.slow
def test_a_cliport_task_compiles_in_a_process_and_loads_here(tmp_path):
  # its config nests dataclasses (the scene's object shapes): the process gets the config
  # object itself and builds the same env, so its program is the one this process loads
  import jax
  from jax import monitoring
  from jax._src import compilation_cache   # private: a fresh cache for this test alone
  from unipi_jax.data import generate
  env = generate.make_env("packing-boxes-pairs-seen-colors", None, (12, 16))
  goals = generate.demo_goal_fn(env, 0)(np.arange(1, dtype=np.int32))
  hits = []
  listen = lambda event, **kw: hits.append(event) if event.endswith("cache_hits") else None
  monitoring.register_event_listener(listen)
  shared_cache = jax.config.jax_compilation_cache_dir
  jax.config.update("jax_compilation_cache_dir", str(tmp_path / "cache"))
  compilation_cache.reset_cache()
  try:
    fns, seconds = generate.compile_batch_fns(
        {"packing-boxes-pairs-seen-colors": (env, env.config.episode_length, 1, goals)},
        processes=1)
  finally:
    monitoring.unregister_event_listener(listen)
    jax.config.update("jax_compilation_cache_dir", shared_cache)
    compilation_cache.reset_cache()
  assert hits and seconds > 0
  out = fns["packing-boxes-pairs-seen-colors"](jax.random.key(0), np.arange(1, dtype=np.int32),
                                               goals)
  assert out["frames"].shape == (1, env.config.episode_length + 1, 12, 16, 3)
  with pytest.raises(ValueError, match="processes=-1"):
    generate.compile_batch_fns({"x": (env, 1, 1, goals)}, processes=-1)


def test_tasks_written_at_once_store_what_one_at_a_time_stores(tiny_tasks, tmp_path, monkeypatch):
  """Two tasks written at once (stand-in batch programs: episode i of task k has frames all
  i + 100 k) store the same shards, summaries and arrays as one task at a time; each task's
  batches are made in a thread of its own. (mixed_dir, written at once with the real
  programs, equals a task written alone: test_the_programs_compiled_at_once_...)"""
  import threading
  import jax.numpy as jnp
  from unipi_jax.data import generate
  envs = mixed.make_envs("tiny_turn,tiny_spin", (12, 16))
  threads = {}

  def program(k, t):
    def fn(key, idx, goals):
      threads.setdefault(t, set()).add(threading.current_thread().name)
      n = idx.shape[0]
      v = (idx + 100 * k).astype(jnp.uint8)[:, None, None, None, None]
      return {"frames": jnp.broadcast_to(v, (n, 81, 12, 16, 3)), "actions": jnp.zeros((n, 80, 7)),
              "qpos": jnp.zeros((n, 81, 6)), "goal": goals, "success": idx % 2 == 0}
    return fn

  monkeypatch.setattr(mixed, "start_compiles", lambda e, *a, **k: generate.Programs.ready(
      {t: program(i, t) for i, t in enumerate(e)}))
  got = {}
  for n in (2, 1):
    threads.clear()
    out = str(tmp_path / f"t{n}")
    got[n] = mixed.write_mixed(envs, 11, out, batch_size=3, episodes_per_shard=2, progress=False,
                               task_threads=n)
    got[n]["arrays_read"] = dataset.DemoDataset.open(out).load()
    names = set().union(*threads.values())
    assert len(names) == n and all(len(v) == 1 for v in threads.values())
  a, b = got[2], got[1]
  assert [e["file"] for e in a["shards"]] == [e["file"] for e in b["shards"]]
  assert a["tasks"] == b["tasks"] and a["episodes"] == 11
  x, y = a["arrays_read"], b["arrays_read"]
  assert sorted(x) == sorted(y)
  for k in x:
    np.testing.assert_array_equal(x[k], y[k])
  assert sorted(set(x["frames"][:, 0, 0, 0, 0].tolist())) == list(range(6)) + list(range(100, 105))


def test_in_threads_keeps_task_order_and_raises_the_failure():
  import threading
  b_done = threading.Event()

  def fn(t):               # "a" finishes only after "b": the results still come in task order
    if t == "a":
      assert b_done.wait(10)
    if t == "b":
      b_done.set()
    return t.upper()

  assert list(mixed._in_threads(fn, ["a", "b", "c"], 2).items()) == [
      ("a", "A"), ("b", "B"), ("c", "C")]
  started = []

  def fails(t):
    started.append(t)
    if t == "b":
      raise RuntimeError("task b failed")
    return t

  with pytest.raises(RuntimeError, match="task b failed"):
    mixed._in_threads(fails, ["a", "b"], 2)
  assert sorted(started) == ["a", "b"]
  assert mixed._in_threads(str.upper, ["a", "b"], 1) == {"a": "A", "b": "B"}


def test_compile_only_compiles_the_programs_a_run_uses_and_writes_nothing(tiny_tasks, tmp_path,
                                                                          monkeypatch):
  from unipi_jax.data import generate
  seen = []

  class Record(generate.Programs):
    def __init__(self, jobs, threads=None, processes=0):
      seen.append({t: (int(j[1]), int(j[2]), np.asarray(j[3]).shape, j[4], processes)
                   for t, j in jobs.items()})
      super().__init__(jobs, threads, processes)
  monkeypatch.setattr(generate, "Programs", Record)
  out = str(tmp_path / "d")
  cmd = ["--task", "tiny_turn,tiny_spin", "--episodes", "7", "--out", out, "--frame_stride", "2",
         "--compile_processes", "1", *ARGS]
  summary = generate_data.main(cmd + ["--compile_only"])
  assert summary["compile_only"] and summary["tasks"] == ["tiny_spin", "tiny_turn"]
  assert summary["compile_seconds"] > 0 and os.path.isdir(summary["cache"])
  assert not os.path.exists(os.path.join(out, store.MANIFEST))   # no data
  generate_data.main(cmd)
  # 4 and 3 episodes at --batch 3: balanced batches of 2 and 3, 80 steps at stride 2
  assert seen[0] == seen[1] == {"tiny_turn": (80, 2, (2, seen[0]["tiny_turn"][2][1]), 2, 1),
                                "tiny_spin": (80, 3, (3, seen[0]["tiny_spin"][2][1]), 2, 1)}
  assert store.load_manifest(out)["complete"]
  # a complete dataset: --compile_only still compiles every task's program
  generate_data.main(cmd + ["--compile_only"])
  assert seen[2] == seen[0]
  with pytest.raises(ValueError, match=r"--compile_only with --task 'tiny_turn' and "
                                       r"--compile_processes 1; expected a mixed dataset"):
    generate_data.main(["--task", "tiny_turn", "--episodes", "4", "--out", out,
                        "--compile_processes", "1", "--compile_only"])
  with pytest.raises(ValueError, match=r"--compile_processes 0; expected a mixed dataset"):
    generate_data.main(cmd[:-len(ARGS) - 2] + ARGS + ["--compile_only"])


def test_a_task_is_written_while_another_still_compiles(tiny_tasks, tmp_path, monkeypatch,
                                                        capsys):
  """Each task starts as soon as its own program is ready: tiny_spin's compile (a stand-in)
  finishes only once tiny_turn's episodes are being made, which waiting for every program
  first would never allow."""
  import threading
  import jax.numpy as jnp
  from unipi_jax.data import generate
  envs = mixed.make_envs("tiny_turn,tiny_spin", (12, 16))
  turn_ran = threading.Event()

  def program(k, on_call=None):
    def fn(key, idx, goals):
      if on_call:
        on_call.set()
      n = idx.shape[0]
      v = (idx + 100 * k).astype(jnp.uint8)[:, None, None, None, None]
      return {"frames": jnp.broadcast_to(v, (n, 81, 12, 16, 3)), "actions": jnp.zeros((n, 80, 7)),
              "qpos": jnp.zeros((n, 81, 6)), "goal": goals, "success": idx >= 0}
    return fn

  def compile_stand_in(env, length, batch_size, goals, frame_stride=1):
    if env is envs["tiny_spin"]:
      if not turn_ran.wait(60):
        raise TimeoutError("tiny_spin's program was waited for before tiny_turn ran")
      return program(1)
    return program(0, turn_ran)

  monkeypatch.setattr(generate, "compile_batch_fn", compile_stand_in)
  timings = {}
  out = str(tmp_path / "d")
  m = mixed.write_mixed(envs, 5, out, batch_size=3, episodes_per_shard=2, task_threads=1,
                        timings=timings)
  assert m["complete"] and m["episodes"] == 5 and turn_ran.is_set()
  ready, written = timings["program_ready_s"], timings["written_s"]
  assert sorted(ready) == sorted(written) == ["tiny_spin", "tiny_turn"]
  assert ready["tiny_turn"] <= written["tiny_turn"] and ready["tiny_spin"] > ready["tiny_turn"]
  data = dataset.DemoDataset.open(out).load()
  assert sorted(set(data["frames"][:, 0, 0, 0, 0].tolist())) == [0, 1, 2, 100, 101]
  err = capsys.readouterr().out
  assert "[mixed] tiny_turn: program ready at " in err and "episodes of 2 task(s) written" in err


def test_programs_hand_out_each_program_once_and_ready_ones_as_they_are(monkeypatch):
  from unipi_jax.data import generate
  calls = []
  monkeypatch.setattr(generate, "compile_batch_fn", lambda *job: calls.append(job) or job[0])
  with generate.Programs({"a": ("A", 1, 1, None), "b": ("B", 1, 1, None)}, threads=2) as p:
    assert "a" in p and "c" not in p and len(p) == 2
    assert p.get("b") == "B" and p.get("b") == "B" and p.get("a") == "A"
    assert sorted(p.ready_s) == ["a", "b"] and all(v >= 0 for v in p.ready_s.values())
  assert sorted(c[0] for c in calls) == ["A", "B"]         # each compiled once
  ready = generate.Programs.ready({"x": len})
  assert ready.get("x") is len and ready.ready_s == {"x": 0.0} and "x" in ready
  with pytest.raises(ValueError, match="processes=-1; expected >= 0"):
    generate.Programs({}, processes=-1)
