"""How well inverse dynamics models read datasets' frames (unipi_jax.eval.idm_readout).

  python -m experiments.idm_readout --idm pretrained/paint_place/idm[,RUN2] \
      --data DEMOS[,REDRAWN] [--episodes N] [--skip N] [--thresholds 0.5,0.98] [--out FILE.json]

One row per (IDM, dataset): tool-tip error, suction accuracy, and the share of
release pairs (the step the executor must let go) and of carrying pairs read
right at each suction threshold. On a dataset of experiments.denoise_demos
this measures the IDM on the planner's frames with true labels. `--skip N`
starts at episode N (e.g. past the episodes an IDM was fine-tuned on).
"""
import argparse
import os
import sys

from experiments.cli import run_main
from unipi_jax import atomic
from unipi_jax.data.dataset import DemoDataset
from unipi_jax.eval import idm_readout
from unipi_jax.eval.trained import load_trained
from unipi_jax.planning.actions import space_of_config


def parse_args(argv):
  p = argparse.ArgumentParser(prog="python -m experiments.idm_readout", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--idm", required=True, help="comma-separated IDM runs or exported folders")
  p.add_argument("--data", required=True, help="comma-separated datasets")
  p.add_argument("--episodes", type=int, default=0, help="episodes per dataset (0: all)")
  p.add_argument("--skip", type=int, default=0, help="first episode to read")
  p.add_argument("--thresholds", default="0.5,0.98")
  p.add_argument("--batch", type=int, default=64)
  p.add_argument("--out", default=None, help="write the rows as JSON here")
  return p.parse_args(argv)


def short_names(paths):
  """{path: its last folder name, or as many trailing folders as keep the names apart}."""
  parts = {p: os.path.normpath(os.path.abspath(p)).split(os.sep) for p in paths}
  for k in range(1, max(len(v) for v in parts.values()) + 1):
    names = {p: "/".join(v[-k:]) for p, v in parts.items()}
    if len(set(names.values())) == len(set(paths)):
      return names
  return {p: p for p in paths}


def main(argv=None):
  a = parse_args(sys.argv[1:] if argv is None else argv)
  thresholds = [float(t) for t in a.thresholds.split(",")]
  if any(not 0.0 < t < 1.0 for t in thresholds):
    raise ValueError(f"--thresholds={a.thresholds!r}; expected probabilities in (0, 1)")
  if a.episodes < 0 or a.skip < 0 or a.batch < 1:
    raise ValueError(f"--episodes={a.episodes}, --skip={a.skip}, --batch={a.batch}; expected "
                     ">= 0, >= 0 and >= 1")
  datasets = {}
  for d in a.data.split(","):
    ds = DemoDataset.open(d)
    if a.skip >= ds.episodes:
      raise ValueError(f"--skip={a.skip}: {d} holds {ds.episodes} episodes")
    arrays = ds.load(["frames", "actions"])
    stop = ds.episodes if not a.episodes else min(ds.episodes, a.skip + a.episodes)
    stride = int((ds.manifest.get("config") or {}).get("frame_stride", 1))
    datasets[d] = ({k: v[a.skip:stop] for k, v in arrays.items()}, stride)
  rows = {}
  idms, datas = a.idm.split(","), list(datasets)
  idm_names, data_names = short_names(idms), short_names(datas)
  for path in idms:
    any_data = next(iter(datasets.values()))[0]["frames"]
    idm = load_trained(path, frame_shape=tuple(any_data.shape[2:]))
    fn = lambda x, idm=idm: idm.predict_actions(x)
    for d, (arrays, stride) in datasets.items():
      name = f"{idm_names[path]} on {data_names[d]}"
      rows[name] = idm_readout.readout(
          fn, space_of_config(idm.config), arrays["frames"], arrays["actions"],
          stored_stride=stride, frame_gap=idm.config.idm.frame_gap,
          action_offset=idm.config.idm.action_offset, thresholds=thresholds, batch=a.batch)
      rows[name].update(idm=os.path.abspath(path), idm_step=idm.step, data=os.path.abspath(d),
                        episodes=int(arrays["frames"].shape[0]), skip=a.skip)
  print(idm_readout.markdown(rows, thresholds))
  if a.out:
    atomic.write_json(a.out, rows, sort_keys=True)
  return rows


if __name__ == "__main__":
  run_main(main, prog="experiments.idm_readout")
