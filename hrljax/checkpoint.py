"""Pytrees of arrays to ``.npz`` + a JSON manifest and back — never pickle.

A checkpoint named ``PREFIX`` is two files:

* ``PREFIX.npz``: one array per pytree leaf, keyed by the leaf's pytree path
  (``jax.tree_util.keystr``, e.g. ``.blocks['high'].core.n_fits``); loaded with
  ``allow_pickle=False``, so reading a file cannot run code;
* ``PREFIX.json``: the manifest — ``format``, ``campaign``, ``settings`` (any JSON dict the caller
  wants checked on load), ``epoch``, the tree structure (``treedef``), every leaf's ``key``,
  ``shape`` and ``dtype``, and ``sha256``, a hash over the keys, shapes, dtypes and bytes of
  every array.

Both files are written to a temporary file in the same directory and moved in place with
``os.replace`` (atomic on POSIX), the ``.npz`` first: the manifest is the commit mark, so a
process killed at any point leaves either the previous checkpoint or the new one, never half of
one. :func:`load_checkpoint` checks everything it can against what the caller expects (campaign,
settings, structure, shapes, dtypes, hash) and raises :class:`CheckpointError` with a sentence
saying what is wrong and what to do; it never writes.

``write_npz`` writes an ``.npz`` whose bytes depend only on its arrays (fixed zip timestamps),
so two runs that computed the same arrays produce byte-identical files.

Every leaf is stored in its own dtype — whatever the run's precision policy made it (float32 or
float64 floats, 32- or 64-bit integers, bools, PRNG key data) — and loaded back in it: a leaf whose
dtype differs from the manifest's or from the template's is refused. Callers record the precision
policy in ``settings`` (the experiments do), so a resume in another precision is refused before
any array is read.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import zipfile
from typing import Any, Mapping, NamedTuple, Optional

import jax
import numpy as np

FORMAT = "hrljax-checkpoint/1"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing, corrupt, or made by another campaign or settings."""


class Checkpoint(NamedTuple):
    tree: Any
    manifest: dict


def _to_numpy(leaf) -> np.ndarray:
    if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
        leaf = jax.random.key_data(leaf)
    return np.asarray(leaf)


def flatten(tree) -> tuple[dict, Any]:
    """``({pytree path: numpy array}, treedef)`` in leaf order."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
    arrays = {}
    for path, leaf in leaves:
        key = jax.tree_util.keystr(path) or "."
        if key in arrays:  # cannot happen for dicts / NamedTuples / tuples, but never overwrite silently
            raise CheckpointError(f"two leaves share the pytree path {key!r}; cannot checkpoint this tree")
        arrays[key] = _to_numpy(leaf)
    return arrays, treedef


def _specs(tree) -> tuple[dict, Any]:
    """``({pytree path: (shape, numpy dtype, prng impl or None)}, treedef)`` without copying any array."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
    specs = {}
    for path, leaf in leaves:
        key = jax.tree_util.keystr(path) or "."
        dtype = getattr(leaf, "dtype", None)
        if dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
            data = jax.eval_shape(jax.random.key_data, leaf)
            specs[key] = (tuple(data.shape), np.dtype(data.dtype), jax.random.key_impl(leaf))
        else:
            a = leaf if hasattr(leaf, "shape") and dtype is not None else np.asarray(leaf)
            specs[key] = (tuple(a.shape), np.dtype(a.dtype), None)
    return specs, treedef


def array_hash(arrays: Mapping[str, np.ndarray]) -> str:
    """sha256 over every array's key, dtype, shape and bytes, in the given order."""
    h = hashlib.sha256()
    for key, a in arrays.items():
        a = np.ascontiguousarray(a)
        h.update(key.encode())
        h.update(str(a.dtype).encode())
        h.update(repr(a.shape).encode())
        h.update(memoryview(a).cast("B") if a.size else b"")
    return h.hexdigest()


def _atomic_write(path: str, write) -> None:
    """``write(file)`` into a temporary file next to ``path``, then ``os.replace`` it onto ``path``."""
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=d)
    try:
        os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp makes 0600; give the file the usual permissions
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def current_umask() -> int:
    """The process's umask (read without changing it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _write_npz_to(f, arrays: Mapping[str, np.ndarray]) -> None:
    with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as z:
        for key, a in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(a), allow_pickle=False)
            z.writestr(info, buf.getvalue())


def write_npz(path: str, arrays: Mapping[str, np.ndarray]) -> None:
    """Atomically write ``arrays`` as an uncompressed ``.npz`` whose bytes depend only on the arrays."""
    _atomic_write(path, lambda f: _write_npz_to(f, {k: np.asarray(v) for k, v in arrays.items()}))


def write_json(path: str, obj) -> None:
    """Atomically write ``obj`` as indented JSON."""
    _atomic_write(path, lambda f: f.write((json.dumps(obj, indent=2, sort_keys=False) + "\n").encode()))


def save_checkpoint(prefix: str, tree, campaign: str = "", settings: Optional[dict] = None, epoch: int = 0,
                    extra: Optional[dict] = None) -> dict:
    """Write ``tree`` (a pytree of arrays) as ``prefix.npz`` + ``prefix.json``; returns the manifest."""
    arrays, treedef = flatten(tree)
    manifest = {
        "format": FORMAT,
        "campaign": campaign,
        "settings": settings or {},
        "epoch": int(epoch),
        "treedef": str(treedef),
        "leaves": [{"key": k, "shape": list(a.shape), "dtype": str(a.dtype)} for k, a in arrays.items()],
        "sha256": array_hash(arrays),
        "npz": os.path.basename(prefix) + ".npz",
    }
    if extra:
        manifest["extra"] = extra
    json.dumps(manifest)  # fail before writing anything if settings are not JSON
    write_npz(prefix + ".npz", arrays)
    write_json(prefix + ".json", manifest)
    return manifest


def read_manifest(prefix: str) -> dict:
    path = prefix + ".json"
    try:
        with open(path) as f:
            manifest = json.load(f)
    except FileNotFoundError:
        raise CheckpointError(f"no checkpoint manifest at {path}") from None
    except (OSError, ValueError) as err:
        raise CheckpointError(f"checkpoint manifest {path} is corrupt ({err}); delete it or run without --resume") \
            from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an hrljax checkpoint manifest (format "
                              f"{manifest.get('format') if isinstance(manifest, dict) else None!r}, "
                              f"expected {FORMAT!r})")
    return manifest


def _diff(expected: dict, found: dict) -> str:
    keys = sorted(set(expected) | set(found))
    parts = [f"{k}: checkpoint {found.get(k, '<missing>')!r}, now {expected.get(k, '<missing>')!r}"
             for k in keys if expected.get(k, "<missing>") != found.get(k, "<missing>")]
    return "; ".join(parts)


def load_checkpoint(prefix: str, template=None, campaign: Optional[str] = None,
                    settings: Optional[dict] = None) -> Checkpoint:
    """Read and validate the checkpoint ``prefix``; returns ``Checkpoint(tree, manifest)``.

    ``template`` (a pytree with the expected structure, e.g. a freshly initialised state) fixes the
    tree structure, leaf shapes and dtypes; without it the tree is a dict ``{path: array}``.
    ``campaign`` and ``settings``, when given, must equal the manifest's. Any mismatch or damage
    raises :class:`CheckpointError`.
    """
    manifest = read_manifest(prefix)
    where = prefix + ".json"
    if campaign is not None and manifest.get("campaign") != campaign:
        raise CheckpointError(f"checkpoint {where} belongs to campaign {manifest.get('campaign')!r}, not "
                              f"{campaign!r}; point --out elsewhere or run without --resume")
    if settings is not None:
        found = manifest.get("settings", {})
        expected = json.loads(json.dumps(settings))  # tuples -> lists, as stored
        if found != expected:
            raise CheckpointError(f"checkpoint {where} was made with other settings ({_diff(expected, found)}); "
                                  "resume with the same settings or run without --resume")
    npz = os.path.join(os.path.dirname(os.path.abspath(prefix)), manifest.get("npz", os.path.basename(prefix) + ".npz"))
    try:
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint arrays {npz} are missing (manifest {where} exists); "
                              "delete the checkpoint or run without --resume") from None
    except Exception as err:  # zipfile.BadZipFile, ValueError from a damaged .npy, EOFError, ...
        raise CheckpointError(f"checkpoint arrays {npz} are corrupt ({type(err).__name__}: {err}); "
                              "delete the checkpoint or run without --resume") from None
    listed = [leaf["key"] for leaf in manifest["leaves"]]
    if sorted(arrays) != sorted(listed):
        missing = sorted(set(listed) - set(arrays))
        unknown = sorted(set(arrays) - set(listed))
        raise CheckpointError(f"checkpoint arrays {npz} do not match their manifest (missing {missing[:3]}, "
                              f"unexpected {unknown[:3]}); the checkpoint is corrupt")
    for leaf in manifest["leaves"]:
        a = arrays[leaf["key"]]
        if list(a.shape) != leaf["shape"] or str(a.dtype) != leaf["dtype"]:
            raise CheckpointError(f"checkpoint arrays {npz}: {leaf['key']} is {a.dtype}{list(a.shape)}, the "
                                  f"manifest says {leaf['dtype']}{leaf['shape']}; the checkpoint is corrupt")
    arrays = {k: arrays[k] for k in listed}
    if array_hash(arrays) != manifest.get("sha256"):
        raise CheckpointError(f"checkpoint arrays {npz} do not match the hash in {where}; the checkpoint is "
                              "corrupt — delete it or run without --resume")
    if template is None:
        return Checkpoint(arrays, manifest)

    expected, treedef = _specs(template)
    if str(treedef) != manifest.get("treedef"):
        raise CheckpointError(f"checkpoint {where} holds a differently structured state than this program "
                              "builds (another diagram or version?); run without --resume")
    leaves = []
    for key, (shape, dtype, impl) in expected.items():
        got = arrays.get(key)
        if got is None or got.shape != shape or got.dtype != dtype:
            desc = "missing" if got is None else f"{got.dtype}{list(got.shape)}"
            raise CheckpointError(f"checkpoint {where}: {key} is {desc}, this program expects "
                                  f"{dtype}{list(shape)}; run with the same settings or without --resume")
        leaves.append(got if impl is None else jax.random.wrap_key_data(got, impl=impl))
    tree = jax.tree_util.tree_unflatten(treedef, leaves)
    return Checkpoint(tree, manifest)


def remove_checkpoint(prefix: str) -> None:
    """Delete ``prefix.json`` (first: the commit mark) and ``prefix.npz`` if present."""
    for suffix in (".json", ".npz"):
        try:
            os.unlink(prefix + suffix)
        except FileNotFoundError:
            pass
