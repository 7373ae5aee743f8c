"""Writes a small HDF5 file in RoboMimic's schema by rolling out robosuite (no download)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from torchrl_d2r.envs.robosuite import make_robosuite_sim

__all__ = ["write_robomimic_hdf5"]


def write_robomimic_hdf5(path: Path, *, num_demos: int = 2, steps: int = 12, place_from: int = 8,
                         seed: int = 0) -> dict:
    """Rolls out PickPlaceCan with small random actions and, from step ``place_from`` on, moves the
    can into its target bin (the gripper stays far away), so that ``_check_success()`` turns true.

    Returns the per-demo success of every stored state, computed in the rollout itself.
    """
    import h5py

    sim_env = make_robosuite_sim("PickPlaceCan", render=False)
    rng = np.random.default_rng(seed)
    truth = {}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(
            {"env_name": "PickPlaceCan", "type": 1, "env_kwargs": {"robots": ["Panda"], "control_freq": 20}}
        )
        total = 0
        for d in range(num_demos):
            np.random.seed(seed + d)
            sim_env.reset()
            model_xml = sim_env.sim.model.get_xml()
            can = next(o for o in sim_env.objects if o.name == "Can")
            joint = can.joints[0]
            target = sim_env.target_bin_placements[sim_env.object_to_id[can.name.lower()]]
            states, actions, success = [], [], []
            for t in range(steps):
                if t >= place_from:
                    sim_env.sim.data.set_joint_qpos(joint, np.r_[target[:2], sim_env.bin2_pos[2] + 0.05, 1, 0, 0, 0])
                    sim_env.sim.data.set_joint_qvel(joint, np.zeros(6))
                    sim_env.sim.forward()
                states.append(sim_env.sim.get_state().flatten())
                success.append(bool(sim_env._check_success()))
                action = np.zeros(7)
                action[:3] = rng.uniform(-0.2, 0.2, 3)
                actions.append(action)
                sim_env.step(action)
            g = data.create_group(f"demo_{d}")
            g.attrs["num_samples"] = steps
            g.attrs["model_file"] = model_xml
            g.create_dataset("states", data=np.stack(states))
            g.create_dataset("actions", data=np.stack(actions))
            g.create_dataset("rewards", data=np.array(success[1:] + [success[-1]], dtype=np.float64))
            g.create_dataset("dones", data=np.eye(steps)[-1])
            truth[d] = success
            total += steps
        data.attrs["total"] = total
    sim_env.close()
    return truth
