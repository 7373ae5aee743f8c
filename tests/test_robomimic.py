"""``d2r convert-robomimic`` on a small HDF5 in RoboMimic's schema made by rolling out robosuite."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from torchrl_d2r.cli import main
from torchrl_d2r.data import PrefixClipDataset, read_demo_episodes
from torchrl_d2r.testing import write_robomimic_hdf5


@pytest.fixture(scope="module")
def robomimic_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("robomimic") / "can_ph.hdf5"
    truth = write_robomimic_hdf5(path, num_demos=2, steps=12, place_from=8)
    return path, truth


@pytest.mark.slow
def test_convert_round_trips(robomimic_file, tmp_path):
    path, truth = robomimic_file
    out = tmp_path / "can"
    assert main(["convert-robomimic", str(path), "--out", str(out), "--policy-camera", "robot0_eye_in_hand"]) == 0
    eps = read_demo_episodes(out, progress=False)
    assert len(eps) == 2
    with h5py.File(path) as f:
        for d, ep in enumerate(eps):
            states_success = truth[d]
            # row t is rendered at states[t]; its label is the success of the next state
            assert ep.success.tolist() == states_success[1:] + [states_success[-1]]
            assert np.allclose(ep.action, f[f"data/demo_{d}/actions"][()])
            img = ep.images["agentview"]
            assert img.shape == (12, 224, 224, 3)
            assert ep.images["robot0_eye_in_hand_84"].shape == (12, 84, 84, 3)
            # the can was moved into its bin from state 8 on: the frames must show it
            moved = np.abs(img[8].astype(int) - img[7].astype(int)).mean()
            still = np.abs(img[7].astype(int) - img[6].astype(int)).mean()
            assert moved > 3 * still
            assert ep.task.startswith("A can is placed in a bin")
    d_sub = PrefixClipDataset(eps, camera="agentview", num_demos=2, num_test=0)
    # frame t shows states[t]: the first positive frame is 8, the first that shows the can in its bin
    assert len(d_sub) == 24 and d_sub.labels().tolist() == ([False] * 8 + [True] * 4) * 2
    official = PrefixClipDataset(eps, camera="agentview", num_demos=2, num_test=0, alignment="official")
    assert official.labels().tolist() == ([False] * 7 + [True] * 5) * 2


@pytest.mark.slow
def test_first_positive_frame_satisfies_the_success_predicate_in_the_simulator(robomimic_file, tmp_path):
    """The label alignment, checked against robosuite itself: the first frame D_sub labels a success shows a
    state for which the task's ``_check_success()`` holds, and the frame before it one for which it does not.
    The official alignment labels that frame before a success (the documented difference)."""
    from torchrl_d2r.envs.robosuite import make_robosuite_sim

    path, _ = robomimic_file
    out = tmp_path / "can"
    assert main(["convert-robomimic", str(path), "--out", str(out)]) == 0
    eps = read_demo_episodes(out, progress=False)
    d_sub = PrefixClipDataset(eps, camera="agentview", num_demos=2, num_test=0, success_once_is_enough=False)
    official = PrefixClipDataset(eps, camera="agentview", num_demos=2, num_test=0, success_once_is_enough=False,
                                 alignment="official")
    sim = make_robosuite_sim("PickPlaceCan", render=False)

    def success_of_state(demo, t: int) -> bool:  # robosuite's predicate on the stored state itself
        sim.sim.set_state_from_flattened(demo["states"][t])
        sim.sim.forward()
        return bool(sim._check_success())

    try:
        with h5py.File(path) as f:
            for d in range(2):
                demo = f[f"data/demo_{d}"]
                sim.reset()
                sim.reset_from_xml_string(sim.edit_model_xml(demo.attrs["model_file"]))
                first = next(c.t for c in d_sub if c.demo == d and c.label)
                assert success_of_state(demo, first) and not success_of_state(demo, first - 1)
                # every frame's label is its own state's success
                for c in (c for c in d_sub if c.demo == d):
                    assert c.label == success_of_state(demo, c.t), c.t
                first_official = next(c.t for c in official if c.demo == d and c.label)
                assert first_official == first - 1 and not success_of_state(demo, first_official)
    finally:
        sim.close()


@pytest.mark.slow
def test_states_are_replayed_into_the_state_vector(robomimic_file, tmp_path):
    """The converter's state vector is robosuite's own observation at the stored state, the same as
    a live rollout observed at that state."""
    from torchrl_d2r.envs.robosuite import make_robosuite_sim

    path, _ = robomimic_file
    out = tmp_path / "can"
    main(["convert-robomimic", str(path), "--out", str(out), "--max-demos", "1"])
    ep = read_demo_episodes(out, cameras=[], progress=False)[0]
    sim = make_robosuite_sim("PickPlaceCan", render=False)
    with h5py.File(path) as f:
        np.random.seed(0)  # the fixture's demo 0 was recorded right after this reset
        sim.reset()
        for t in range(5):  # replay demo 0 live: step 5's observation comes from robosuite's own step
            sim.sim.set_state_from_flattened(f["data/demo_0/states"][t])
            sim.sim.forward()
            obs, *_ = sim.step(f["data/demo_0/actions"][t])
        assert np.allclose(sim.sim.get_state().flatten(), f["data/demo_0/states"][5], atol=1e-6)
    sim.close()
    want = np.concatenate([obs["robot0_proprio-state"], obs["object-state"]]).astype(np.float32)
    diff = np.abs(ep.state[5] - want)
    # a live step computes observations before its last mj_forward: velocities differ by ~1e-4
    assert np.allclose(ep.state[5], want, atol=1e-3), (np.flatnonzero(diff > 1e-3), diff.max())


def test_not_a_robomimic_file(tmp_path, capsys):
    bad = tmp_path / "bad.hdf5"
    with h5py.File(bad, "w") as f:
        f.create_group("data")
    assert main(["convert-robomimic", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "not a RoboMimic dataset" in capsys.readouterr().err
