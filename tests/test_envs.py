"""The simulated tasks as TorchRL environments, on real MetaWorld and robosuite."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_d2r.envs import get_task_info, list_tasks, make_batched_env, make_env

MW = "metaworld/coffee-push"
RS = "robosuite/can"


def _noise_score(img: np.ndarray) -> float:
    """Mean absolute difference of horizontally adjacent pixels: ~5-10 for a rendered scene, ~85 for
    uniform noise (the robosuite/numba failure mode)."""
    return float(np.abs(np.diff(img.astype(np.int16), axis=1)).mean())


# ---- task registry and bad input --------------------------------------------------------------

def test_task_registry_has_the_papers_tasks_and_every_metaworld_task():
    tasks = list_tasks()
    for t in ["metaworld/assembly", "metaworld/box-close", "metaworld/coffee-push", "metaworld/stick-pull",
              "robosuite/can", "robosuite/square"]:
        assert t in tasks
    assert len([t for t in tasks if t.startswith("metaworld/")]) >= 45
    assert get_task_info("metaworld/box-close").instruction == "grasp the cover and close the box with it"
    assert get_task_info("metaworld/reach-v3").scene == "reach-v3"
    info = get_task_info("robosuite/square")
    assert (info.scene, info.max_steps, info.critic_camera, info.num_test_demos) == (
        "NutAssemblySquare", 300, "agentview", 10)


def test_unknown_task_lists_the_valid_ones():
    with pytest.raises(ValueError, match="Unknown task 'metaworld/no-such-task'.*metaworld/box-close"):
        make_env("metaworld/no-such-task")
    with pytest.raises(ValueError, match="robosuite/square"):
        make_env("robosuite/lift")


@pytest.mark.parametrize("task", [MW, RS])
def test_unknown_camera_lists_the_valid_ones(task):
    valid = "corner2" if task == MW else "agentview"
    with pytest.raises(ValueError, match=f"unknown camera 'nope'.*{valid}"):
        make_env(task, critic_pixels=True, critic_camera="nope")


def test_camera_without_its_pixels_flag_is_an_error():
    with pytest.raises(ValueError, match="pixels=True"):
        make_env(MW, policy_camera="corner2")


# ---- specs: single, serial, parallel, with and without pixels ---------------------------------

@pytest.mark.parametrize("task", [MW, RS])
@pytest.mark.parametrize("pixels", [False, True])
def test_check_env_specs_single(task, pixels):
    env = make_env(task, critic_pixels=pixels, pixels=pixels, reward_mode="gt_sparse", seed=0)
    try:
        check_env_specs(env)
        td = env.reset()
        if pixels:
            assert td["critic_pixels"].shape == (224, 224, 3) and td["critic_pixels"].dtype == torch.uint8
            assert td["pixels"].shape == (84, 84, 3)
            assert _noise_score(td["critic_pixels"].numpy()) < 30
        else:
            assert "pixels" not in td.keys() and "critic_pixels" not in td.keys()
    finally:
        env.close(raise_if_closed=False)


@pytest.mark.slow
@pytest.mark.parametrize("task", [MW, RS])
@pytest.mark.parametrize("parallel", [False, True])
@pytest.mark.parametrize("pixels", [False, True])
def test_check_env_specs_batched(task, parallel, pixels):
    env = make_batched_env(task, 2, parallel=parallel, seed=0, critic_pixels=pixels, critic_size=64,
                           max_steps=4)
    try:
        check_env_specs(env)
        td = env.rollout(6, break_when_any_done=False)
        assert td.batch_size == (2, 6)
        # worker i is seeded with seed + i: different initial states
        assert not torch.equal(td["observation"][0, 0], td["observation"][1, 0])
        if pixels:
            assert td["next", "critic_pixels"].shape == (2, 6, 64, 64, 3)
    finally:
        env.close(raise_if_closed=False)


# ---- episodes, rewards, success ---------------------------------------------------------------

def test_fixed_length_episodes_truncate_at_the_last_step_only():
    env = make_env(MW, max_steps=7, seed=0)
    td = env.rollout(14, break_when_any_done=False)  # two episodes, auto-reset in between
    done = td["next", "done"].squeeze(-1)
    assert done.nonzero().squeeze(-1).tolist() == [6, 13]
    assert torch.equal(td["next", "truncated"], td["next", "done"])
    assert not td["next", "terminated"].any()
    assert td["next", "step_count"].squeeze(-1).tolist() == list(range(1, 8)) * 2
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(td[6].exclude("next"))  # stepping past the end without reset
    env.close()


def test_default_episode_lengths_follow_ibrl():
    assert get_task_info(MW).max_steps == 100 and get_task_info(MW).action_repeat == 2
    env = make_env(MW)
    assert env.max_steps == 100 and env.action_repeat == 2
    env.close()


def _scripted_rollout(env):
    from metaworld.policies import ENV_POLICY_MAP

    policy = ENV_POLICY_MAP[env.scene]()
    td = env.reset()
    out = []
    for _ in range(env.max_steps):
        td["action"] = torch.as_tensor(policy.get_action(env.last_sim_obs), dtype=torch.float32)
        step = env.step(td)
        out.append(step["next"].select("success", "reward").clone())
        td = step["next"]
    return torch.stack(out)


@pytest.mark.parametrize("reward_mode", ["none", "gt_sparse", "gt_step"])
def test_reward_modes(reward_mode):
    env = make_env(MW, reward_mode=reward_mode, seed=1)
    traj = _scripted_rollout(env)
    env.close()
    success, reward = traj["success"].squeeze(-1), traj["reward"].squeeze(-1)
    assert success.any(), "the scripted policy should solve coffee-push"
    if reward_mode == "none":
        assert (reward == 0).all()
    elif reward_mode == "gt_step":
        assert torch.equal(reward, success.float())
    else:
        assert (reward[:-1] == 0).all() and reward[-1] == float(success[-1])


@pytest.mark.parametrize("task", ["assembly", "box-close", "coffee-push", "stick-pull"])
def test_scripted_policies_reach_success_within_the_fixed_length(task):
    # action repeat 2 is what makes 100 policy steps enough (box-close needs ~120 simulator steps)
    env = make_env(f"metaworld/{task}", seed=0)
    success = _scripted_rollout(env)["success"].squeeze(-1)
    env.close()
    assert not success[0]
    assert success.any()


def test_seeding_is_reproducible():
    a, b = make_env(MW, seed=5), make_env(MW, seed=5)
    c = make_env(MW, seed=6)
    ra = a.rollout(3, policy=lambda td: td.set("action", torch.zeros(4)))
    rb = b.rollout(3, policy=lambda td: td.set("action", torch.zeros(4)))
    rc = c.rollout(3, policy=lambda td: td.set("action", torch.zeros(4)))
    assert torch.equal(ra["next", "observation"], rb["next", "observation"])
    assert not torch.equal(ra["observation"][0], rc["observation"][0])
    for e in (a, b, c):
        e.close()


# ---- images: upright, not mirrored, not noise, shadows option --------------------------------

def _free_joint(model, name: str | None) -> int:
    if name is not None:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    return next(j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE)


def _body_centroid(env, camera: str, body: int) -> np.ndarray:
    model, _ = env._mj_model_data()
    seg = env._render_camera(camera, 224, segmentation=True)
    subtree = {body}
    for b in range(model.nbody):  # bodies are ordered parents first
        if model.body_parentid[b] in subtree and b != 0:
            subtree.add(b)
    geoms = np.flatnonzero(np.isin(model.geom_bodyid, list(subtree)))
    mask = (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM) & np.isin(seg[..., 0], geoms)
    assert mask.sum() > 10, "the test object must be visible"
    rows, cols = np.nonzero(mask)
    return np.array([rows.mean(), cols.mean()])


@pytest.mark.parametrize("task,joint", [(MW, None), ("metaworld/box-close", None), (RS, "Can_joint0")])
def test_critic_images_are_upright_and_not_mirrored(task, joint):
    """Moving an object up in the world moves it up in the image; moving it to the viewer's right
    (forward x up, from the camera's own pose) moves it right. A vertical flip or a mirror fails one."""
    env = make_env(task, critic_pixels=True, seed=0)
    env.reset()
    camera = env.cameras["critic_pixels"].camera
    model, data = env._mj_model_data()
    j = _free_joint(model, joint)
    adr, body = model.jnt_qposadr[j], model.jnt_bodyid[j]
    base = data.qpos[adr:adr + 3].copy()
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    forward = -data.cam_xmat[cam].reshape(3, 3)[:, 2]
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)

    def centroid_at(pos):
        data.qpos[adr:adr + 3] = pos
        mujoco.mj_forward(model, data)
        return _body_centroid(env, camera, body)

    c0 = centroid_at(base)
    c_up = centroid_at(base + [0, 0, 0.08])
    c_right = centroid_at(base + 0.06 * right)
    env.close()
    assert c_up[0] < c0[0] - 3, f"up in the world should be up in the image: rows {c0[0]:.1f} -> {c_up[0]:.1f}"
    assert c_right[1] > c0[1] + 3, f"viewer's right should be image right: cols {c0[1]:.1f} -> {c_right[1]:.1f}"


def test_robosuite_frames_are_not_noise_over_a_rollout():
    env = make_env(RS, critic_pixels=True, seed=0, max_steps=6)
    td = env.rollout(6)
    env.close()
    scores = [_noise_score(img) for img in td["next", "critic_pixels"].numpy()]
    assert max(scores) < 30, scores


def test_shadows_option_changes_the_image_and_is_on_by_default():
    on, off = make_env(MW, critic_pixels=True, seed=0), make_env(MW, critic_pixels=True, seed=0, shadows=False)
    assert on.shadows and not off.shadows
    img_on, img_off = on.reset()["critic_pixels"].float(), off.reset()["critic_pixels"].float()
    on.close()
    off.close()
    assert (img_on - img_off).abs().mean() > 0.5  # what the critic sees changes: hence on by default


def test_policy_view_is_the_critic_view_resized_when_it_is_the_same_camera():
    env = make_env(MW, pixels=True, critic_pixels=True, seed=0, policy_size=96)
    td = env.reset()
    env.close()
    import cv2

    want = cv2.resize(td["critic_pixels"].numpy(), (96, 96), interpolation=cv2.INTER_AREA)
    assert np.array_equal(td["pixels"].numpy(), want)


def test_gt_step_reward_is_torchrls_success_reward():
    """``reward_mode="gt_step"`` pays what TorchRL's ``SuccessReward`` pays over the same env without a reward:
    the step's success, step by step (the env writes it itself only so that every worker and spec check sees it
    without a transform stack; ``gt_sparse``, success at the last step, has no TorchRL counterpart)."""
    from metaworld.policies import ENV_POLICY_MAP
    from torchrl.envs import TransformedEnv
    from torchrl.envs.transforms import SuccessReward

    task = "metaworld/reach"
    env = make_env(task, reward_mode="gt_step", max_steps=40, seed=3)
    policy = ENV_POLICY_MAP[get_task_info(task).scene]()
    low, high = env.action_spec.space.low.numpy(), env.action_spec.space.high.numpy()
    td, actions, want = env.reset(), [], []
    for _ in range(40):  # the scripted policy, so that the task is solved at some steps
        td["action"] = torch.from_numpy(np.clip(policy.get_action(env.last_sim_obs), low, high).astype(np.float32))
        actions.append(td["action"].clone())
        td = env.step(td)["next"]
        want.append(float(td["reward"]))
    env.close()
    other = TransformedEnv(make_env(task, reward_mode="none", max_steps=40, seed=3),
                           SuccessReward(success_key="success"))
    td, got = other.reset(), []
    for a in actions:  # the same actions from the same seeded reset: the simulator is deterministic
        td["action"] = a
        td = other.step(td)["next"]
        got.append(float(td["reward"]))
    other.close()
    assert got == want and sum(want) > 0
