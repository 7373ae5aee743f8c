"""The ``d2r`` command line."""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from collections.abc import Sequence

from torchrl_d2r import __version__

__all__ = ["main", "build_parser"]


def _prepare_out(out: str, overwrite: bool) -> None:
    """Removes an existing LeRobot dataset at ``out`` if asked; never anything else."""
    path = Path(out)
    if not path.exists() or not overwrite:
        return
    if not (path / "meta" / "info.json").is_file():
        raise FileExistsError(f"{path} exists and is not a LeRobot dataset; --overwrite only replaces datasets.")
    shutil.rmtree(path)


def _cmd_collect(args: argparse.Namespace) -> int:
    from torchrl_d2r.data import collect_scripted_demos

    _prepare_out(args.out, args.overwrite)

    result = collect_scripted_demos(
        args.task,
        args.episodes,
        args.out,
        seed=args.seed,
        max_steps=args.max_steps,
        policy_pixels=args.policy_pixels,
        policy_size=args.policy_size,
        critic_size=args.critic_size,
        keep_failures=args.keep_failures,
        max_attempts=args.max_attempts,
        shadows=not args.no_shadows,
    )
    print(
        f"wrote {result.accepted} demos of {args.task} to {result.path} "
        f"({result.rejected} of {result.attempts} rolled-out episodes rejected: last frame not a success)"
    )
    return 0


def _cmd_convert_robomimic(args: argparse.Namespace) -> int:
    from torchrl_d2r.data.robomimic import convert_robomimic

    _prepare_out(args.out, args.overwrite)

    result = convert_robomimic(
        args.file,
        args.out,
        critic_camera=args.critic_camera,
        critic_size=args.critic_size,
        policy_camera=args.policy_camera,
        policy_size=args.policy_size,
        max_demos=args.max_demos,
        shadows=not args.no_shadows,
    )
    print(f"wrote {result.accepted} demos from {args.file} to {result.path}")
    return 0


def _cmd_tiny_vlm(args: argparse.Namespace) -> int:
    from torchrl_d2r.vlm.tiny import build_tiny_qwen3_vl

    path = build_tiny_qwen3_vl(args.out, seed=args.seed)
    print(f"wrote a tiny Qwen3-VL with RANDOM WEIGHTS to {path} (real architecture and processor; its answers "
          "are meaningless: for smoke runs and tests only)")
    return 0


def _cmd_serve(args: argparse.Namespace) -> int:
    import torch

    from torchrl_d2r.vlm.server import make_server
    from torchrl_d2r.vlm.transformers_backend import TransformersVLM

    torch.set_num_threads(args.threads)
    backend = TransformersVLM(args.model, device=args.device)
    server = make_server(backend, host=args.host, port=args.port, model_name=args.served_model_name)
    host, port = server.server_address[:2]
    print(f"serving {backend.name} on http://{host}:{port}/v1", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``d2r`` (one subcommand per pipeline step)."""
    parser = argparse.ArgumentParser(
        prog="d2r",
        description="Demo2Reward: turn a frozen VLM into a reliable reward for robot RL (TorchRL-native).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("collect", help="record scripted MetaWorld demos as a LeRobot v3 dataset")
    p.add_argument("--task", required=True, help="e.g. metaworld/box-close")
    p.add_argument("--episodes", type=int, default=3, help="demos to record (default 3)")
    p.add_argument("--out", required=True, help="new dataset folder")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=None, help="episode length (default: the task's)")
    p.add_argument("--policy-pixels", action="store_true", help="also record the policy view")
    p.add_argument("--policy-size", type=int, default=84)
    p.add_argument("--critic-size", type=int, default=224)
    p.add_argument("--keep-failures", action="store_true", help="write episodes that do not end in success too")
    p.add_argument("--max-attempts", type=int, default=None, help="give up after this many episodes")
    p.add_argument("--no-shadows", action="store_true", help="render without shadows (faster, looks different)")
    p.set_defaults(func=_cmd_collect)

    p = sub.add_parser("convert-robomimic", help="replay a RoboMimic HDF5 file into a LeRobot v3 dataset")
    p.add_argument("file", help="RoboMimic HDF5 file (e.g. can/ph/low_dim_v15.hdf5)")
    p.add_argument("--out", required=True, help="new dataset folder")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    p.add_argument("--critic-camera", default="agentview")
    p.add_argument("--critic-size", type=int, default=224)
    p.add_argument("--policy-camera", default=None, help="also record this camera as the policy view")
    p.add_argument("--policy-size", type=int, default=84)
    p.add_argument("--max-demos", type=int, default=None)
    p.add_argument("--no-shadows", action="store_true")
    p.set_defaults(func=_cmd_convert_robomimic)

    p = sub.add_parser("tiny-vlm", help="build a tiny random-weight Qwen3-VL (for smoke runs and tests)")
    p.add_argument("--out", required=True, help="model folder")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_cmd_tiny_vlm)

    p = sub.add_parser("serve", help="serve a transformers VLM over an OpenAI-compatible API (tests, smoke runs)")
    p.add_argument("--model", required=True, help="hub id or folder")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000, help="0 picks a free port (printed)")
    p.add_argument("--device", default="auto")
    p.add_argument("--served-model-name", default=None)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.set_defaults(func=_cmd_serve)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``d2r`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return args.func(args)
    except (ValueError, FileExistsError, FileNotFoundError, RuntimeError) as err:
        print(f"d2r {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
