"""Test helpers: honest doubles of VLMs, envs and servers, for this project's tests and benchmarks and for
anyone extending it (as :mod:`torchrl.testing` is for TorchRL). Nothing here is a model: every double says what
it computes in its name and docstring, and none is ever presented as a VLM's judgement.

- :mod:`~torchrl_d2r.testing.doubles`: VLM-backend doubles (:class:`LastFrameBrightnessBackend`,
  :class:`UnscoredBackend`, :class:`KeywordThresholdCritic`, :class:`ProseAnswerCritic`, :class:`ListMetaCritic`,
  :class:`ScriptedTextBackend`), synthetic demos (:func:`progress_demos`) and MetaWorld envs behind the
  brightness double (:func:`make_brightness_reward_env`, :func:`make_pixel_env`).
- :mod:`~torchrl_d2r.testing.servers`: loopback OpenAI-compatible servers that fail on purpose
  (:class:`FaultServer`, :class:`NeverAnsweringServer`).
- :mod:`~torchrl_d2r.testing.latency_server`: :class:`LatencySlotServer`, a stand-in for a batching inference
  server (fixed slots, fixed latency per request, slot occupancy recorded), and the seeded doubles it serves.
- :mod:`~torchrl_d2r.testing.episode_env`: :class:`EpisodeEnv`, a fast seeded env with every key the reward
  transforms read.
- :mod:`~torchrl_d2r.testing.sparse_reach`: :class:`SparseReachEnv`, a sparse-reward reaching task, and its
  scripted demonstrator (:func:`scripted_policy`), for learning tests.
- :mod:`~torchrl_d2r.testing.robomimic_fixture`: :func:`write_robomimic_hdf5`, a small RoboMimic-schema file
  rolled out in robosuite (no download).

The tiny random-weight Qwen3-VL (:func:`torchrl_d2r.vlm.tiny.build_tiny_qwen3_vl`) and the minimal server
(:func:`torchrl_d2r.vlm.server.make_server`) stay in :mod:`torchrl_d2r.vlm`: ``d2r tiny-vlm`` and ``d2r serve``
offer them to users for smoke runs, and the in-process backend reads the tiny model's random-weight marker.
"""
from __future__ import annotations

from torchrl_d2r.testing.doubles import (KeywordThresholdCritic, LastFrameBrightnessBackend, ListMetaCritic,
                                         ProseAnswerCritic, ScriptedTextBackend, UnscoredBackend,
                                         make_brightness_reward_env, make_pixel_env, progress_demos)
from torchrl_d2r.testing.episode_env import EpisodeEnv, make_episode_env
from torchrl_d2r.testing.robomimic_fixture import write_robomimic_hdf5
from torchrl_d2r.testing.servers import FaultServer, NeverAnsweringServer, logprob_answer
from torchrl_d2r.testing.sparse_reach import SparseReachEnv, scripted_policy

__all__ = [
    "EpisodeEnv",
    "FaultServer",
    "KeywordThresholdCritic",
    "LastFrameBrightnessBackend",
    "ListMetaCritic",
    "NeverAnsweringServer",
    "ProseAnswerCritic",
    "ScriptedTextBackend",
    "SparseReachEnv",
    "UnscoredBackend",
    "logprob_answer",
    "make_brightness_reward_env",
    "make_episode_env",
    "make_pixel_env",
    "progress_demos",
    "scripted_policy",
    "write_robomimic_hdf5",
]
