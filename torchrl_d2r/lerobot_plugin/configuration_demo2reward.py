"""The ``"demo2reward"`` LeRobot reward-model config (registered with LeRobot's ``RewardModelConfig`` on import)."""
from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.configs.rewards import RewardModelConfig

from torchrl_d2r.vlm.base import DEFAULT_ANSWER_RULE

__all__ = ["Demo2RewardConfig"]


@RewardModelConfig.register_subclass("demo2reward")
@dataclass
class Demo2RewardConfig(RewardModelConfig):
    """Demo2Reward's critic (VLM-SD, :class:`~torchrl_d2r.critics.VLMSuccessDetector`) as a LeRobot reward model.

    Zero-shot like LeRobot's TOPReward: no weights of its own; the VLM is ``critic``.

    Args:
        critic: the VLM: a model id, a folder, or an OpenAI-compatible server URL
            (:func:`~torchrl_d2r.vlm.make_backend`'s string).
        instruction: an instruction spec: ``run:PATH`` (a ``d2r optimize`` run's ``best.json``), ``preset:NAME``
            (the paper's), or the text itself (:func:`~torchrl_d2r.critics.presets.resolve_instruction`).
        image_key: the batch key of the clip's frames, ``[B, T, C, H, W]`` (LeRobot's float images in [0, 1], or
            ``uint8``).
        num_frames: frames the critic reads, uniformly subsampled from each clip (the paper: 5).
        threshold: success where P("1") > threshold (0.5: P("1") > P("0")).
        answer_rule: what a malformed answer means (``official`` / ``renormalize``).
        output: ``"decision"`` (the 0/1 reward, as the paper pays) or ``"probability"`` (P("1")).
    """

    critic: str = "Qwen/Qwen3-VL-8B-Instruct"
    instruction: str | None = None
    image_key: str = "observation.images.top"
    num_frames: int = 5
    threshold: float = 0.5
    answer_rule: str = DEFAULT_ANSWER_RULE
    output: str = "decision"
    input_features: dict[str, PolicyFeature] = field(default_factory=dict)
    output_features: dict[str, PolicyFeature] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.instruction is None:
            raise ValueError("Demo2RewardConfig: give instruction (run:PATH, preset:NAME or the text).")
        if self.output not in ("decision", "probability"):
            raise ValueError(f"Demo2RewardConfig: output is 'decision' or 'probability', got {self.output!r}.")
        if not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"Demo2RewardConfig: threshold must be in [0, 1], got {self.threshold}.")
        self.input_features.setdefault(self.image_key, PolicyFeature(shape=(3, 224, 224), type=FeatureType.VISUAL))
        self.output_features.setdefault("reward", PolicyFeature(shape=(1,), type=FeatureType.REWARD))
