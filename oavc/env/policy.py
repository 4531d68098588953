"""A trained policy as plain numpy arrays: the file format, loading, checking, evaluating.

File format (``.npz``, written by :meth:`Policy.save`; any framework can export to it with
``numpy.savez``; read with ``allow_pickle=False``):

============================== ============ ===================================================
array                          shape        meaning
============================== ============ ===================================================
``format``                     ()           the string ``"oavc-policy/1"``
``inputs``                     (k,)         observation keys (:data:`oavc.env.observation.KEYS`)
                                            whose entries, each flattened in C order and
                                            concatenated in this order, are the F features
``input_offset``, ``input_scale`` (F,)      features are ``(x - offset) / scale`` (scale > 0)
``weights_0`` ... ``weights_{L-1}`` (o, i)  layer l: ``h = tanh(W_l h + b_l)``; the last layer
``biases_0`` ... ``biases_{L-1}``   (o,)    has o = 2 (tanh keeps the action in [-1, 1]^2)
``max_halfplanes``, ``max_neighbours`` ()   the observation's K and M (integers)
``neighbour_range``, ``step``  ()           m (:class:`oavc.env.observation.Interface`)
============================== ============ ===================================================

Every hidden layer and the output use tanh; L >= 1 (L = 1 is a linear policy squashed by tanh).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from oavc.env.observation import KEYS, Interface

FORMAT = "oavc-policy/1"
#: the policy trained by ``make train`` and shipped with the package (the ``learned`` default)
DEFAULT_POLICY = Path(__file__).resolve().parent / "policies" / "default.npz"
_MAX_FEATURES = 100_000


class PolicyError(ValueError):
    """A policy file that cannot be used (the message says why)."""


@dataclass(frozen=True)
class Policy:
    """A tanh network from observation features to actions in [-1, 1]^2.

    Attributes
    ----------
    inputs : tuple of str
        The observation keys that make the features, in order.
    offset, scale : np.ndarray
        Feature normalisation, shape (F,).
    weights, biases : tuple of np.ndarray
        Layer l: ``weights[l]`` (o_l, i_l), ``biases[l]`` (o_l,); the last o is 2.
    interface : Interface
        The observation shapes and action scale it was trained with.
    """

    inputs: tuple[str, ...]
    offset: np.ndarray
    scale: np.ndarray
    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    interface: Interface

    def __post_init__(self):
        unknown = [key for key in self.inputs if key not in KEYS]
        if not self.inputs or unknown:
            raise PolicyError(
                f"inputs must name observation keys ({', '.join(KEYS)}); got {list(self.inputs)}"
            )
        shapes = self.interface.shapes()
        features = sum(int(np.prod(shapes[key])) for key in self.inputs)
        if self.offset.shape != (features,) or self.scale.shape != (features,):
            raise PolicyError(
                f"input_offset and input_scale must have shape ({features},) for these inputs, "
                f"got {self.offset.shape} and {self.scale.shape}"
            )
        if not (np.isfinite(self.scale).all() and (self.scale > 0).all()):
            raise PolicyError("input_scale must be finite and > 0")
        if not self.weights or len(self.weights) != len(self.biases):
            raise PolicyError("needs weights_0..weights_{L-1} and biases_0..biases_{L-1}, L >= 1")
        width = features
        for layer, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                raise PolicyError(
                    f"layer {layer}: weights_{layer} must be (o, {width}) and biases_{layer} "
                    f"(o,), got {w.shape} and {b.shape}"
                )
            width = w.shape[0]
        if width != 2:
            raise PolicyError(f"the last layer must have 2 outputs (the action), got {width}")
        for name, array in (("input_offset", self.offset), *self._named_layers()):
            if not np.isfinite(array).all():
                raise PolicyError(f"{name} has non-finite entries")

    def _named_layers(self):
        for layer, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            yield f"weights_{layer}", w
            yield f"biases_{layer}", b

    @property
    def n_parameters(self) -> int:
        """Weights and biases in all layers."""
        return int(sum(w.size + b.size for w, b in zip(self.weights, self.biases, strict=True)))

    def features(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The normalised features of stacked observations, shape (k, F)."""
        k = len(obs[self.inputs[0]])
        x = np.concatenate(
            [np.asarray(obs[key], dtype=float).reshape(k, -1) for key in self.inputs], 1
        )
        return (x - self.offset) / self.scale

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Actions of stacked observations, shape (k, 2), in [-1, 1]."""
        h = self.features(obs)
        for w, b in zip(self.weights, self.biases, strict=True):
            h = np.tanh(h @ w.T + b)
        return h

    def save(self, path: str | Path) -> None:
        """Write the policy in the format of this module (``numpy.savez``)."""
        arrays = {
            "format": np.array(FORMAT),
            "inputs": np.array(self.inputs),
            "input_offset": self.offset,
            "input_scale": self.scale,
            **{k: np.asarray(v) for k, v in self.interface.to_dict().items()},
        }
        for name, array in self._named_layers():
            arrays[name] = array
        with open(path, "wb") as handle:
            np.savez(handle, **arrays)

    @classmethod
    def linear(
        cls,
        inputs: tuple[str, ...],
        parameters: np.ndarray,
        interface: Interface,
        scale: np.ndarray | None = None,
    ) -> Policy:
        """A one-layer policy ``tanh(W x + b)`` from a flat parameter vector (W row-major, then b)."""
        shapes = interface.shapes()
        features = sum(int(np.prod(shapes[key])) for key in inputs)
        theta = np.asarray(parameters, dtype=float).reshape(-1)
        if theta.size != 2 * features + 2:
            raise PolicyError(
                f"a linear policy on {features} features has {2 * features + 2} parameters, got {theta.size}"
            )
        return cls(
            inputs=tuple(inputs),
            offset=np.zeros(features),
            scale=np.ones(features) if scale is None else np.asarray(scale, dtype=float),
            weights=(theta[: 2 * features].reshape(2, features),),
            biases=(theta[2 * features :].copy(),),
            interface=interface,
        )


def load_policy(path: str | Path) -> Policy:
    """Read and check a policy file.

    Raises
    ------
    PolicyError
        Naming the file and what is wrong (missing, not an ``.npz``, an array missing, a wrong
        shape, a non-finite value, an unknown format or observation key).
    """
    file = Path(path)
    if not file.is_file():
        raise PolicyError(
            f"policy file {str(file)!r}: {'not a file' if file.exists() else 'not found'}"
        )
    if not zipfile.is_zipfile(file):
        raise PolicyError(f"policy file {str(file)!r}: not an .npz archive (numpy.savez)")
    try:
        with np.load(file, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise PolicyError(f"policy file {str(file)!r}: not a readable .npz ({exc})") from None
    try:
        return _from_arrays(arrays)
    except PolicyError as exc:
        raise PolicyError(f"policy file {str(file)!r}: {exc}") from None


def _from_arrays(arrays: dict[str, np.ndarray]) -> Policy:
    def need(key: str) -> np.ndarray:
        if key not in arrays:
            raise PolicyError(f"array {key!r} is missing")
        return arrays[key]

    fmt = need("format")
    if fmt.shape != () or fmt.dtype.kind != "U" or str(fmt) != FORMAT:
        raise PolicyError(f"format must be {FORMAT!r}, got {fmt!r}")
    inputs = need("inputs")
    if inputs.ndim != 1 or inputs.dtype.kind != "U":
        raise PolicyError("inputs must be a 1-d array of strings")

    def number(key: str, integer: bool):
        value = need(key)
        if value.shape != () or value.dtype.kind not in ("iu" if integer else "iuf"):
            raise PolicyError(f"{key} must be a single {'integer' if integer else 'number'}")
        return int(value) if integer else float(value)

    try:
        interface = Interface(
            max_halfplanes=number("max_halfplanes", True),
            max_neighbours=number("max_neighbours", True),
            neighbour_range=number("neighbour_range", False),
            step=number("step", False),
        )
    except ValueError as exc:
        raise PolicyError(str(exc)) from None
    weights, biases = [], []
    while f"weights_{len(weights)}" in arrays:
        layer = len(weights)
        weights.append(_floats(need(f"weights_{layer}"), f"weights_{layer}"))
        biases.append(_floats(need(f"biases_{layer}"), f"biases_{layer}"))
    offset = _floats(need("input_offset"), "input_offset")
    if offset.size > _MAX_FEATURES:
        raise PolicyError(f"more than {_MAX_FEATURES} features")
    return Policy(
        inputs=tuple(str(key) for key in inputs),
        offset=offset,
        scale=_floats(need("input_scale"), "input_scale"),
        weights=tuple(weights),
        biases=tuple(biases),
        interface=interface,
    )


def _floats(array: np.ndarray, name: str) -> np.ndarray:
    if array.dtype.kind not in "iuf":
        raise PolicyError(f"{name} must be numbers, got dtype {array.dtype}")
    return np.asarray(array, dtype=float)
