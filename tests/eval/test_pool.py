"""Pooling evaluations of several seeds into one table (eval.pool, experiments.pool_results)."""
import json

import pytest

from experiments import compare_results, pool_results
from unipi_jax.envs import registry
from unipi_jax.eval import harness, pool

STAGES = ("grasped", "dipped", "painted", "regrasped", "placed", "success")


@pytest.fixture(scope="module")
def env():
  return registry.make("paint_place")


def _texts(env, split, kind):
  table = env.goal_table(split)
  return [env.instruction(g) for g, k in zip(table, env.goal_kinds(table))
          if env.GOAL_KINDS[k] == kind]


def _run(env, seed, outcomes, **settings):
  """A results.json dict: outcomes {split: [(kind, number of stages reached)]}."""
  episodes = {}
  for split, rows in outcomes.items():
    episodes[split] = [{"instruction": _texts(env, split, kind)[i], "success": n == len(STAGES),
                        "reached": list(STAGES[:n])} for i, (kind, n) in enumerate(rows)]
  return {"settings": {"policy": "unipi", "execution": "E", "seed": seed, "batch_size": 16,
                       "backend": "cpu", **settings},
          "episodes": episodes}


def test_pooled_table_and_breakdowns_hand_counted(env):
  a = _run(env, 0, {"seen": [("place", 6), ("relation", 1)],
                    "novel": [("place", 2), ("relation", 6)]})
  b = _run(env, 1, {"seen": [("place", 0), ("relation", 6), ("place", 6)],
                    "novel": [("relation", 0)]}, batch_size=8, backend="gpu")
  a["settings"]["plans"], b["settings"]["plans"] = "runs/plans_s0", "runs/plans_s1"  # a seed's own
  p = pool.pool([a, b], env, names=["a", "b"], bootstrap=0)
  seen, novel = p["table"]["seen"], p["table"]["novel"]
  assert (seen["place"]["successes"], seen["place"]["episodes"]) == (2, 3)
  assert (seen["relation"]["successes"], seen["relation"]["episodes"]) == (1, 2)
  assert seen["all"]["mean"] == pytest.approx(60.0)
  assert (novel["relation"]["successes"], novel["relation"]["episodes"]) == (1, 2)
  assert novel["place"]["mean"] == 0.0
  # seen: place reached 6, 0, 6 stages; relation 1, 6
  assert p["progress_by_kind"]["seen"]["place"]["grasped"]["mean"] == pytest.approx(200 / 3)
  assert p["progress_by_kind"]["seen"]["relation"]["grasped"]["mean"] == 100.0
  assert p["progress_by_kind"]["seen"]["relation"]["dipped"]["mean"] == 50.0
  assert p["progress"]["novel"]["dipped"]["successes"] == 2     # novel reached 2, 6, 0
  assert [r["successes"] for r in p["runs"]] == [{"seen": 1, "novel": 1}, {"seen": 2, "novel": 0}]
  assert "seed" not in p["settings"] and p["settings"]["policy"] == "unipi"
  assert "| seen relation | 100.0 | 50.0 | 50.0 | 50.0 | 50.0 | 50.0 |" in p["breakdown_markdown"]


def test_runs_without_stages_pool_their_table_only(env):
  a = _run(env, 0, {"seen": [("place", 6)]})
  for e in a["episodes"]["seen"]:
    del e["reached"]
  p = pool.pool([a, _run(env, 1, {"seen": [("relation", 0)]})], env, bootstrap=0)
  assert p["table"]["seen"]["all"]["episodes"] == 2 and p["progress"] == {}
  assert p["breakdown_markdown"] == ""


def test_what_cannot_be_pooled_is_refused(env):
  a = _run(env, 0, {"seen": [("place", 6)]})
  with pytest.raises(ValueError, match="b and a both have seed=0"):
    pool.pool([a, _run(env, 0, {"seen": [("place", 1)]})], env, names=["a", "b"])
  with pytest.raises(ValueError, match=r"b: setting execution='F' differs from a's 'E'"):
    pool.pool([a, _run(env, 1, {"seen": [("place", 1)]}, execution="F")], env, names=["a", "b"])
  with pytest.raises(ValueError, match=r"splits \['novel'\] differ"):
    pool.pool([a, _run(env, 1, {"novel": [("place", 1)]})], env, names=["a", "b"])
  bad = _run(env, 1, {"seen": [("place", 1)]})
  bad["episodes"]["seen"][0]["instruction"] = "put a gold block in the box"
  with pytest.raises(ValueError, match="'put a gold block in the box' is not in PaintPlaceEnv's"):
    pool.pool([a, bad], env)
  with pytest.raises(ValueError, match="no evaluations"):
    pool.pool([], env)


def test_the_command_writes_the_pooled_report(env, tmp_path, capsys):
  dirs = []
  for seed, rows in ((3, [("place", 6), ("relation", 2)]), (4, [("relation", 6)])):
    d = tmp_path / f"s{seed}"
    d.mkdir()
    (d / harness.RESULTS_FILE).write_text(json.dumps(_run(env, seed, {"seen": rows})))
    dirs.append(str(d))
  out = tmp_path / "pooled"
  pool_results.main(dirs + ["--out", str(out), "--bootstrap", "0"])
  data = json.loads((out / harness.RESULTS_FILE).read_text())
  assert data["table"]["seen"]["relation"]["successes"] == 1
  assert data["table"]["seen"]["all"]["episodes"] == 3
  md = (out / harness.REPORT_FILE).read_text()
  assert f"| {dirs[0]} | 3 | 1 / 2 |" in md and f"| {dirs[1]} | 4 | 1 / 1 |" in md
  assert "| seen place | 100.0 |" in md
  assert "seen" in capsys.readouterr().out
  with pytest.raises(ValueError, match="no results.json"):
    pool.load([str(tmp_path)])


def test_sign_test_hand_computed():
  assert pool.sign_test(0, 0) == 1.0
  assert pool.sign_test(1, 6) == pytest.approx(2 * (1 + 7) / 2 ** 7)       # 0.125
  assert pool.sign_test(6, 1) == pool.sign_test(1, 6)
  assert pool.sign_test(0, 5) == pytest.approx(2 / 2 ** 5)                 # 0.0625
  assert pool.sign_test(2, 10) == pytest.approx(2 * (1 + 12 + 66) / 2 ** 12)
  assert pool.sign_test(3, 3) == 1.0                                       # capped at 1


def _paired_sides(env):
  a = [_run(env, 0, {"seen": [("place", 6), ("relation", 6), ("place", 0)], "novel": [("place", 0)]}),
       _run(env, 1, {"seen": [("place", 6)], "novel": [("relation", 0)]})]
  b = [_run(env, 1, {"seen": [("place", 6)], "novel": [("relation", 6)]}),   # listed out of order
       _run(env, 0, {"seen": [("place", 0), ("relation", 6), ("place", 6)], "novel": [("place", 6)]})]
  return a, b


def test_paired_counts_by_hand(env):
  a, b = _paired_sides(env)
  t = pool.paired(a, b, env)["table"]
  # seen place: (A, B) solved (1, 0), (0, 1) on seed 0 and (1, 1) on seed 1
  assert {k: t["seen"]["place"][k] for k in ("episodes", "a_successes", "b_successes", "a_only",
                                             "b_only")} == {"episodes": 3, "a_successes": 2,
                                                            "b_successes": 2, "a_only": 1, "b_only": 1}
  assert t["seen"]["place"]["sign_test_p"] == 1.0
  assert (t["seen"]["all"]["episodes"], t["seen"]["all"]["a_only"]) == (4, 1)
  assert t["seen"]["relation"]["a_only"] == t["seen"]["relation"]["b_only"] == 0
  assert (t["novel"]["all"]["a_successes"], t["novel"]["all"]["b_successes"]) == (0, 2)
  assert t["novel"]["all"]["sign_test_p"] == pytest.approx(0.5)
  assert t["novel"]["all"]["b_mean"] == 100.0 and t["seen"]["place"]["a_mean"] == pytest.approx(200 / 3)


def test_paired_refuses_other_scenes(env):
  a, b = _paired_sides(env)
  with pytest.raises(ValueError, match=r"A has seeds \['0', '1'\], B \['0'\]"):
    pool.paired(a, b[1:], env)
  with pytest.raises(ValueError, match="b1 and b0 both have seed=0"):
    pool.paired(a[:1], [b[1], b[1]], env, names_b=["b0", "b1"])
  swapped = _run(env, 0, {"seen": [("relation", 6), ("place", 6), ("place", 0)],
                          "novel": [("place", 0)]})
  with pytest.raises(ValueError, match=r"a0 / b0: the 'seen' episodes' instructions differ"):
    pool.paired([swapped], [b[1]], env, names_a=["a0"], names_b=["b0"])
  with pytest.raises(ValueError, match="each side needs at least one"):
    pool.paired([], b, env)


def test_compare_results_cli_writes_the_table(env, tmp_path):
  a, b = _paired_sides(env)
  dirs = {}
  for side, runs in (("a", a), ("b", b)):
    for run in runs:
      d = tmp_path / f"{side}{run['settings']['seed']}"
      d.mkdir()
      (d / harness.RESULTS_FILE).write_text(json.dumps(run))
      dirs.setdefault(side, []).append(str(d))
  out = tmp_path / "cmp"
  compare_results.main(["--a", *dirs["a"], "--b", *dirs["b"], "--out", str(out)])
  saved = json.loads((out / harness.RESULTS_FILE).read_text())
  assert saved["table"]["novel"]["all"]["b_only"] == 2
  assert "| novel | 2 | 0 (0.0%) | 2 (100.0%) | 0 | 2 | 0.500 |" in (out / harness.REPORT_FILE).read_text()
