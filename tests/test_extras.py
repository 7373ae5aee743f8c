"""The core install without its extras: each optional part, used without its extra, raises one ImportError that
names the extra (torchrl_d2r.extras). Run in a subprocess that hides the optional packages, as a user's
environment without them would."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

HIDE = """
import sys
for name in sys.argv[1].split(","):
    sys.modules[name] = None  # import raises ModuleNotFoundError(name=name); importlib.util.find_spec gives None
"""


def _run(hidden: str, body: str) -> subprocess.CompletedProcess:
    code = HIDE + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code, hidden], capture_output=True, text=True, timeout=300)


def test_the_core_imports_and_reads_task_names_without_the_simulators():
    out = _run("metaworld,mujoco,robosuite,h5py,ray,hydra", """
        import torchrl_d2r.critics, torchrl_d2r.data, torchrl_d2r.envs, torchrl_d2r.optim, torchrl_d2r.transforms
        import torchrl_d2r.vlm, torchrl_d2r.rl, torchrl_d2r.cli
        from torchrl_d2r.envs import get_task_info
        print(get_task_info("metaworld/assembly").instruction)
        import metaworld
    """)
    assert "pick up a nut and place it onto a peg" in out.stdout, out.stderr
    assert "ModuleNotFoundError" in out.stderr and "metaworld" in out.stderr  # the hiding works: the last line fails


@pytest.mark.parametrize("hidden,body,extra", [
    ("metaworld,mujoco", "from torchrl_d2r.envs import make_env; make_env('metaworld/box-close')", "metaworld"),
    ("metaworld", "from torchrl_d2r.data import collect_scripted_demos; "
                  "collect_scripted_demos('metaworld/box-close', 1, '/tmp/never')", "metaworld"),
    ("robosuite", "from torchrl_d2r.envs import make_env; make_env('robosuite/can')", "robomimic"),
    ("h5py", "from torchrl_d2r.data.robomimic import convert_robomimic; convert_robomimic('/tmp/x.hdf5', '/tmp/y')",
     "robomimic"),
    ("ray", "from torchrl_d2r.rl.collectors import make_collector; "
            "make_collector(lambda: None, None, kind='ray', frames_per_batch=10)", "ray"),
])
def test_a_part_without_its_extra_names_the_extra(hidden, body, extra):
    out = _run(hidden, body)
    assert out.returncode == 1
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("torchrl_d2r.extras.MissingExtraError: "), out.stderr[-2000:]
    assert f'pip install "torchrl_d2r[{extra}]"' in last, last
