"""Episode lists as a user writes them on the command line (``--episodes 0-2,5``), and back; the optimization /
held-out split of such a list."""
from __future__ import annotations

from collections.abc import Sequence

__all__ = ["EpisodeSplit", "episode_ranges", "parse_episodes"]


class EpisodeSplit:
    """The split of ``self.episodes`` (in order) whose first ``self.num_demos`` optimize and the rest are held
    out, for the classes that keep both (:class:`~torchrl_d2r.data.DSubSelection`,
    :class:`~torchrl_d2r.optim.run_data.RunData`)."""

    episodes: list[int]
    num_demos: int

    @property
    def optimize_episodes(self) -> list[int]:
        return self.episodes[:self.num_demos]

    @property
    def test_episodes(self) -> list[int]:
        return self.episodes[self.num_demos:]


def episode_ranges(values: Sequence[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"0-2, 5"``.

    Examples:
        >>> episode_ranges([5, 0, 1, 2])
        '0-2, 5'
    """
    parts, run = [], []
    for v in sorted(values):
        if run and v == run[-1] + 1:
            run.append(v)
            continue
        if run:
            parts.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
        run = [v]
    if run:
        parts.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ", ".join(parts)


def parse_episodes(text: str) -> list[int]:
    """``"0-2,5"`` -> ``[0, 1, 2, 5]``: episode indices as a user writes them (``--episodes``).

    Examples:
        >>> parse_episodes("0-2,5")
        [0, 1, 2, 5]
    """
    out: list[int] = []
    for part in text.replace(" ", "").split(","):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            out.extend(range(int(lo), int(hi) + 1) if sep else [int(lo)])
        except ValueError:
            raise ValueError(f"episodes={text}: {part!r} is not an episode index or a range like 0-4.")
    if not out:
        raise ValueError(f"episodes={text}: no episode indices; write e.g. 0,2,5 or 0-9.")
    if len(set(out)) != len(out):
        raise ValueError(f"episodes={text}: an episode is listed twice.")
    return out
