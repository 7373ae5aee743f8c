"""The recipes' configs, typed: one dataclass per block, one per recipe (hydra structured configs).

Each recipe config names its schema first in its defaults list (``defaults: [ibrl_schema, base, _self_]``), so
hydra composes ``conf/base.yaml``, the ``env``/``reward``/``logger`` groups, the recipe's YAML and the command
line onto it: a key that is not in the schema, or a value of the wrong type (``eval.episodes=five``), is an error
that names the key. The values are the YAML's, where each is explained; the defaults here mirror them
(``tests/test_recipes.py`` checks that ``config.yaml``, ``config_td3.yaml`` and bc's ``config.yaml`` compose to
their schema's defaults, the run name and the demos aside). :func:`~recipes.common.register_configs` stores the
schemas.

Examples:
    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.structured(IBRLConfig)
    >>> cfg.optim.n_steps, OmegaConf.get_type(cfg, "optim").__name__
    (3, 'IBRLOptimConfig')
"""
from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING

from torchrl_d2r.rl.reward_sources import RewardSourceConfig

# ---- the blocks every recipe shares (conf/base.yaml and its groups) -------------------------------------


@dataclass
class EnvConfig:
    """``conf/env/metaworld.yaml``: a MetaWorld task (``torchrl_d2r.envs.make_env``)."""

    task: str = "metaworld/assembly"
    max_steps: int = 100
    pixels: bool = False
    shadows: bool = True
    time_feature: bool = False
    seed: int = 0


#: ``conf/reward/sources.yaml``: the reward source and its options — the library's own typed config, not a copy
#: (a registered reward model's options, e.g. ``threshold`` or RoboCLIP's ``s3d_weights``, go under
#: ``reward.options``: ``+reward.options.threshold=0.3`` on the command line)
RewardConfig = RewardSourceConfig


@dataclass
class LoggerConfig:
    """``conf/logger/*.yaml``: TorchRL's logger (``backend`` empty: none)."""

    backend: str = "csv"
    exp_name: str = MISSING
    log_dir: str = "outputs/rl"


@dataclass
class DemosConfig:
    path: str = MISSING
    num_demos: int = 3
    terminal_at_end: bool = True


@dataclass
class CollectorConfig:
    """Which TorchRL collector (``recipes.common.utils.make_collector``)."""

    kind: str = "sync"
    num_workers: int = 1
    ray_address: str | None = None


@dataclass
class EvalConfig:
    every_frames: int = 2000
    episodes: int = 5


@dataclass
class CheckpointConfig:
    every_frames: int | None = None
    replay_buffer: bool = True
    resume: str | None = None


@dataclass
class RecipeConfig:
    """``conf/base.yaml``: what every recipe's config starts from."""

    env: EnvConfig = field(default_factory=EnvConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    demos: DemosConfig = field(default_factory=DemosConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    device: str | None = "cpu"
    threads: int = 1


# ---- the RL recipes ----------------------------------------------------------------------------------------


@dataclass
class RLCollectorConfig(CollectorConfig):
    total_frames: int = 20000
    frames_per_batch: int = 100
    init_random_frames: int = 0


@dataclass
class ReplayBufferConfig:
    size: int = 50000


@dataclass
class NetworkConfig:
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    latent: int = 50
    num_heads: int = 10
    num_min_heads: int | None = 2


@dataclass
class UpdateConfig:
    """What every RL agent's update takes: the optimizer, the batch, the update-to-data ratio, the n-step targets
    and the target networks' rate (these defaults: IBRL's)."""

    lr: float = 1.0e-4
    batch_size: int = 256
    updates_per_batch: int = 50
    gamma: float = 0.99
    n_steps: int = 3
    tau: float = 0.01
    # null: float32 (the seeded runs); bfloat16: each update's forward under torch.autocast (faster on a GPU or a
    # CPU with AVX512-BF16/AMX; changes the numbers, so seeded runs no longer match float32 logs)
    autocast: str | None = None


@dataclass
class TD3OptimConfig(UpdateConfig):
    """The TD3-style update shared by IBRL and RLPD's TD3 agent."""

    policy_noise: float = 0.1
    noise_clip: float = 0.3
    exploration_noise: float = 0.1


@dataclass
class BCPretrainConfig:
    steps: int = 2000
    lr: float = 1.0e-4
    batch_size: int = 256


@dataclass
class IBRLBCConfig(BCPretrainConfig):
    warmup_episodes: int = 50


@dataclass
class IBRLOptimConfig(TD3OptimConfig):
    actor_mode: str = "ibrl"


@dataclass
class IBRLConfig(RecipeConfig):
    """``recipes/ibrl/config.yaml``."""

    collector: RLCollectorConfig = field(default_factory=RLCollectorConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    bc: IBRLBCConfig = field(default_factory=IBRLBCConfig)
    optim: IBRLOptimConfig = field(default_factory=IBRLOptimConfig)
    replay_buffer: ReplayBufferConfig = field(default_factory=ReplayBufferConfig)


@dataclass
class RLPDCollectorConfig(RLCollectorConfig):
    warmup_episodes: int = 0


@dataclass
class RLPDNetworkConfig(NetworkConfig):
    init: str = "uniform"


@dataclass
class RLPDSACOptimConfig(UpdateConfig):
    """RLPD's SAC (``recipes/rlpd/config.yaml``): UTD 20, 1-step targets."""

    lr: float = 3.0e-4
    updates_per_batch: int = 2000
    n_steps: int = 1
    tau: float = 0.005
    backup_entropy: bool = True
    alpha_init: float = 1.0
    offline_fraction: float = 0.5
    actor_clamp: str = "hard"
    bc_coef: float = 0.0


@dataclass
class RLPDSACConfig(RecipeConfig):
    """``recipes/rlpd/config.yaml`` (and ``config_sac_sparse.yaml``)."""

    agent: str = "sac"
    collector: RLPDCollectorConfig = field(default_factory=RLPDCollectorConfig)
    network: RLPDNetworkConfig = field(default_factory=RLPDNetworkConfig)
    optim: RLPDSACOptimConfig = field(default_factory=RLPDSACOptimConfig)
    replay_buffer: ReplayBufferConfig = field(default_factory=lambda: ReplayBufferConfig(size=100000))


@dataclass
class RLPDTD3OptimConfig(TD3OptimConfig):
    """The IBRL repo's RLPD, and RLPD+BC (``recipes/rlpd/config_td3.yaml``, ``config_td3_bc.yaml``)."""

    offline_fraction: float = 0.5
    actor_clamp: str = "straight_through"
    bc_coef: float = 0.0
    actor_q_norm: float | None = None


@dataclass
class RLPDTD3Config(RecipeConfig):
    agent: str = "td3"
    collector: RLPDCollectorConfig = field(default_factory=lambda: RLPDCollectorConfig(warmup_episodes=50))
    network: RLPDNetworkConfig = field(default_factory=lambda: RLPDNetworkConfig(num_heads=2, num_min_heads=None,
                                                                                 init="orthogonal"))
    optim: RLPDTD3OptimConfig = field(default_factory=RLPDTD3OptimConfig)
    replay_buffer: ReplayBufferConfig = field(default_factory=ReplayBufferConfig)


# ---- BC alone -------------------------------------------------------------------------------------------------


@dataclass
class BCEvalConfig(EvalConfig):
    """The RL cells' evaluation schedule: at ``first_frames`` and every ``every_frames`` up to ``total_frames``."""

    every_frames: int = 2500
    episodes: int = 20
    total_frames: int = 10000
    first_frames: int = 100


@dataclass
class BCNetworkConfig:
    hidden: list[int] = field(default_factory=lambda: [256, 256])


@dataclass
class BCTransitionsConfig:
    """Only the transitions' layout (BC reads the observation and the action)."""

    n_steps: int = 3
    gamma: float = 0.99


@dataclass
class BCConfig(RecipeConfig):
    """``recipes/bc/config.yaml`` (and ``config_rlpd_actor.yaml``)."""

    network: BCNetworkConfig = field(default_factory=BCNetworkConfig)
    bc: BCPretrainConfig = field(default_factory=BCPretrainConfig)
    optim: BCTransitionsConfig = field(default_factory=BCTransitionsConfig)
    eval: BCEvalConfig = field(default_factory=BCEvalConfig)


#: schema name (as the recipe configs' defaults lists name it) -> dataclass
SCHEMAS: dict[str, Any] = {"ibrl_schema": IBRLConfig, "rlpd_sac_schema": RLPDSACConfig,
                           "rlpd_td3_schema": RLPDTD3Config, "bc_schema": BCConfig}
