"""One string to a backend: a model id/folder (in-process) or a server URL."""
from __future__ import annotations

from torchrl_d2r.vlm.base import VLMBackend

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
        from torchrl_d2r.vlm.openai_backend import OpenAIVLM

        url, _, model = spec.partition("#")
        return OpenAIVLM(url, model or None, **kwargs)
    from torchrl_d2r.vlm.transformers_backend import TransformersVLM

    return TransformersVLM(spec, **kwargs)
