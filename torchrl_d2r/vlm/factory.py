"""One string to a backend: a model id/folder (in-process) or a server URL."""
from __future__ import annotations

from torchrl_d2r.vlm.base import VLMBackend
from torchrl_d2r.vlm.openai_backend import OpenAIVLM
from torchrl_d2r.vlm.transformers_backend import TransformersVLM

__all__ = ["make_backend"]


def make_backend(spec: str, **kwargs) -> VLMBackend:
    """``"http(s)://host:port/v1[#model]"`` -> :class:`~torchrl_d2r.vlm.openai_backend.OpenAIVLM`; anything
    else (a hub id or a folder) -> :class:`~torchrl_d2r.vlm.transformers_backend.TransformersVLM`.

    Args:
        spec: the model or server; ``#name`` after a URL picks the served model.
        **kwargs: passed to the backend.

    Examples:
        >>> make_backend("http://localhost:8000/v1#Qwen/Qwen3-VL-8B-Instruct")  # doctest: +SKIP
    """
    if spec.startswith(("http://", "https://")):
        url, _, model = spec.partition("#")
        return OpenAIVLM(url, model or None, **kwargs)
    _check_folder(spec)
    return TransformersVLM(spec, **kwargs)


def _check_folder(spec: str) -> None:
    """A spec that can only be a path (absolute, relative with ``./``, ``../`` or ``~``, or more than one ``/``;
    a hub id is ``<org>/<name>``) must be an existing folder: otherwise transformers would report an invalid
    repo id instead of the missing folder."""
    from pathlib import Path

    if not spec.strip():
        raise ValueError("the model is empty: give a Hugging Face model id (Qwen/Qwen3-VL-8B-Instruct), a local "
                         "model folder, or a server URL (http://host:8000/v1).")
    path = Path(spec).expanduser()
    looks_like_path = spec.startswith(("/", "./", "../", "~")) or spec.count("/") > 1 or path.exists()
    if looks_like_path and not path.is_dir():
        what = "is a file, not a model folder" if path.exists() else "does not exist"
        raise FileNotFoundError(f"{spec}: no such model folder ({path.resolve()} {what}); give a folder holding "
                                "config.json and the weights (e.g. one written by `d2r tiny-vlm --out DIR`), a "
                                "Hugging Face model id <org>/<name>, or a server URL http://host:port/v1.")
