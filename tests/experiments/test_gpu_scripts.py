"""The GPU machine's scripts on this machine, with stand-ins for nvidia-smi and for the long
Python command: CALL_S stops the command 30 s before the call's limit, and what it wrote is
still packed into $OUT."""
import os
import subprocess
import sys
import tarfile
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _stand_ins(tmp_path):
  bin_dir = tmp_path / "bin"
  bin_dir.mkdir()
  (bin_dir / "nvidia-smi").write_text("#!/bin/sh\necho 'Stand-in GPU, 1 MiB'\n")
  # the long command writes a row log, then runs on; anything else is the real interpreter
  (bin_dir / "python3").write_text(f"""#!/bin/sh
case "$*" in
  *"-m experiments.tables"*|*"-m experiments.reproduce"*)
    mkdir -p "$WORKDIR_UNDER_TEST/table2"; echo trained > "$WORKDIR_UNDER_TEST/table2/row.log"
    echo trained > "$WORKDIR_UNDER_TEST/data.log"
    echo started; exec sleep 120;;
esac
exec {sys.executable} "$@"
""")
  for f in bin_dir.iterdir():
    f.chmod(0o755)
  return bin_dir


@pytest.mark.parametrize("script, packed, member", [
    ("gpu_tables.sh 2", "tables.tar.gz", "./table2/row.log"),
    ("gpu_job.sh gpu", "bundle.tar.gz", "./data.log")])
@pytest.mark.parametrize("call_s, expect_stop", [(36, True), (None, False)])
def test_call_limit_stops_the_command_and_still_packs(tmp_path, script, packed, member, call_s,
                                                      expect_stop):
  bin_dir = _stand_ins(tmp_path)
  workdir, out = tmp_path / "w", tmp_path / "out"
  env = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}", OUT=str(out),
             WORKDIR_UNDER_TEST=str(workdir))
  env.pop("CALL_S", None)
  if call_s:
    env["CALL_S"] = str(call_s)
  name, arg = script.split()
  cmd = ["bash", f"experiments/{name}", arg, "100", str(workdir)]
  t0 = time.time()
  try:
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=30 if expect_stop else 8)
  except subprocess.TimeoutExpired:
    assert not expect_stop        # without CALL_S the command runs on
    return
  seconds = time.time() - t0
  assert proc.returncode == 124, proc.stdout + proc.stderr   # timeout's status
  # stopped 30 s before the limit (at 6 s), then packed (gpu_job.sh also logs its progress)
  assert call_s - 31 < seconds < call_s, seconds
  with tarfile.open(out / packed) as tar:
    assert member in tar.getnames()
  log = "tables.log" if name == "gpu_tables.sh" else "job.log"
  assert "started" in (out / log).read_text()


def test_no_time_left_is_refused_before_the_command(tmp_path):
  bin_dir = _stand_ins(tmp_path)
  env = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}", OUT=str(tmp_path / "out"),
             WORKDIR_UNDER_TEST=str(tmp_path / "w"), CALL_S="20")
  for script in ("gpu_tables.sh 2 100", "gpu_job.sh gpu 100"):
    proc = subprocess.run(["bash", *f"experiments/{script}".split(), str(tmp_path / "w")],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 124 and "CALL_S=20: no time left" in proc.stdout, proc.stdout
