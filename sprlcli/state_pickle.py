"""Pickling a checkpoint's loop state, with torch tensors stored as numpy arrays.

A checkpoint's ``state.pkl`` holds the curriculum's torch state (GoalGAN's networks and
their RMSprop state, VDS's Q ensemble and its Adam state) next to numpy arrays and plain
Python values, and the loop writes it every iteration. Pickle reduces a torch tensor through
its storage, about 85 us a tensor: GoalGAN's whole state (40 tensors, 0.7 MiB) took 3.9 ms.
:func:`dump` pickles a plain CPU tensor as ``tensor_from_array(tensor.numpy())`` instead (0.9
ms for that state): the same dtype, shape and values bit for bit, read back as a torch tensor
by a plain ``pickle.load``. Tensors numpy cannot hold or that carry more than their values
(bfloat16, on another device, needing grad, quantized, sparse, a subclass such as
``nn.Parameter``, Python attributes set on them) keep torch's own reduction; so do
checkpoints written before this existed, which load as they did.
"""

from __future__ import annotations

import io
import pickle
import sys
from typing import IO, Any

import numpy as np


def tensor_from_array(array: np.ndarray) -> Any:
    """The torch tensor :func:`dump` stored as ``array`` (sharing its memory)."""
    import torch

    return torch.from_numpy(array)


class _StatePickler(pickle.Pickler):
    def __init__(self, file: IO[bytes], torch: Any) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self._torch = torch

    def reducer_override(self, obj: Any) -> Any:
        # pickle asks only for objects it has no fast path for (not int, str, list, dict...).
        t = self._torch
        if (
            type(obj) is t.Tensor
            and obj.device.type == "cpu"
            and obj.layout == t.strided
            and not obj.requires_grad
            and not obj.is_quantized
            and not obj.is_conj()
            and not obj.is_neg()
            and not vars(obj)  # Python attributes set on it, which torch's pickling keeps
        ):
            try:
                array = obj.numpy()
            except TypeError:  # a dtype numpy has no equivalent of (bfloat16)
                return NotImplemented
            return tensor_from_array, (array,)
        return NotImplemented


def dump(state: Any, fh: IO[bytes]) -> None:
    """Pickle ``state`` into ``fh`` (the highest protocol), tensors as numpy arrays."""
    torch = sys.modules.get("torch")  # not imported: the state cannot hold a tensor
    if torch is None:
        pickle.dump(state, fh, protocol=pickle.HIGHEST_PROTOCOL)
    else:
        _StatePickler(fh, torch).dump(state)


def dumps(state: Any) -> bytes:
    """:func:`dump` into bytes."""
    buffer = io.BytesIO()
    dump(state, buffer)
    return buffer.getvalue()
