"""Checkpoints: pytree <-> .npz + JSON manifest, validated on load, written atomically, never pickled."""
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrljax.checkpoint import (CheckpointError, flatten, load_checkpoint, read_manifest, save_checkpoint,
                               write_npz)


class Inner(NamedTuple):
    W: jax.Array
    std: jax.Array


class Outer(NamedTuple):
    blocks: dict
    key: jax.Array
    t: jax.Array


def tree():
    return Outer(
        blocks={"high": Inner(jnp.arange(6, dtype=jnp.float32).reshape(3, 2), jnp.full((3,), 40.0)),
                "low": (jnp.array([True, False, True]), jnp.zeros((3, 0, 1), jnp.float32)),
                "count": jnp.array([1, 2, 3], jnp.int32)},
        key=jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(0), i))(jnp.arange(3, dtype=jnp.uint32)),
        t=np.int64(7),
    )


SETTINGS = {"algorithm": "h-pgpe", "experiments": 3, "epochs": 25, "points": (0, 3)}


def save(tmp_path, t=None, **kw):
    prefix = str(tmp_path / "epoch-0002")
    kw.setdefault("campaign", "h-pgpe-small")
    kw.setdefault("settings", SETTINGS)
    kw.setdefault("epoch", 2)
    save_checkpoint(prefix, tree() if t is None else t, **kw)
    return prefix


def assert_trees_equal(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)


def test_round_trip_with_template_restores_structure_dtypes_and_values(tmp_path):
    prefix = save(tmp_path)
    ck = load_checkpoint(prefix, template=tree(), campaign="h-pgpe-small", settings=SETTINGS)
    assert_trees_equal(ck.tree, tree())
    assert isinstance(ck.tree, Outer) and isinstance(ck.tree.blocks["high"], Inner)
    assert ck.manifest["epoch"] == 2 and ck.manifest["campaign"] == "h-pgpe-small"


def test_npz_keys_are_pytree_paths_and_manifest_lists_every_leaf(tmp_path):
    prefix = save(tmp_path)
    with np.load(prefix + ".npz", allow_pickle=False) as z:
        files = set(z.files)
    assert ".blocks['high'].W" in files and ".blocks['low'][0]" in files and ".key" in files
    m = read_manifest(prefix)
    assert {leaf["key"] for leaf in m["leaves"]} == files
    high = next(leaf for leaf in m["leaves"] if leaf["key"] == ".blocks['high'].W")
    assert high["shape"] == [3, 2] and high["dtype"] == "float32"
    assert len(m["sha256"]) == 64 and "Outer" in m["treedef"]
    assert m["settings"]["points"] == [0, 3]
    # without a template: a flat dict keyed by path
    ck = load_checkpoint(prefix)
    assert set(ck.tree) == files
    # atomic writes leave no temporary files behind
    assert sorted(os.listdir(tmp_path)) == ["epoch-0002.json", "epoch-0002.npz"]


def _snapshot(tmp_path):
    return {p: (tmp_path / p).read_bytes() for p in sorted(os.listdir(tmp_path))}


def test_wrong_campaign_or_settings_is_a_clear_error_and_nothing_is_touched(tmp_path):
    prefix = save(tmp_path)
    before = _snapshot(tmp_path)
    with pytest.raises(CheckpointError, match="belongs to campaign 'h-pgpe-small', not 'h-pi-small'"):
        load_checkpoint(prefix, tree(), campaign="h-pi-small", settings=SETTINGS)
    with pytest.raises(CheckpointError, match=r"other settings \(epochs: checkpoint 25, now 30\)"):
        load_checkpoint(prefix, tree(), campaign="h-pgpe-small", settings={**SETTINGS, "epochs": 30})
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("damage, words", [
    ("truncate", "corrupt"),
    ("flip", "corrupt"),
    ("delete", "missing"),
    ("manifest", "manifest"),
])
def test_corrupt_checkpoints_are_rejected(tmp_path, damage, words):
    prefix = save(tmp_path)
    npz, js = prefix + ".npz", prefix + ".json"
    data = open(npz, "rb").read()
    if damage == "truncate":
        open(npz, "wb").write(data[: len(data) // 2])
    elif damage == "flip":  # one byte of the float data of the last array: the zip still reads, the hash does not
        arrays, _ = flatten(tree())
        raw = np.asarray(arrays[".blocks['high'].std"]).tobytes()
        i = data.index(raw)
        data = bytearray(data)
        data[i] ^= 0xFF
        open(npz, "wb").write(bytes(data))
    elif damage == "delete":
        os.unlink(npz)
    else:
        open(js, "w").write("{not json")
    before = _snapshot(tmp_path)
    with pytest.raises(CheckpointError, match=words):
        load_checkpoint(prefix, tree(), campaign="h-pgpe-small", settings=SETTINGS)
    assert _snapshot(tmp_path) == before


def test_template_mismatch_is_rejected(tmp_path):
    prefix = save(tmp_path)
    other = tree()._replace(t=np.zeros((2,), np.int64))
    with pytest.raises(CheckpointError, match=r"\.t is int64\[\], this program expects int64\[2\]"):
        load_checkpoint(prefix, other)
    restructured = tree()._replace(blocks={"high": tree().blocks["high"]})
    with pytest.raises(CheckpointError, match="differently structured"):
        load_checkpoint(prefix, restructured)
    with pytest.raises(CheckpointError, match="no checkpoint manifest"):
        load_checkpoint(str(tmp_path / "nothing"))


def test_never_pickles(tmp_path):
    with pytest.raises(ValueError):
        save_checkpoint(str(tmp_path / "obj"), {"x": np.array([{"a": 1}], dtype=object)})
    assert not (tmp_path / "obj.json").exists()
    # a file with a pickled array under a valid manifest is refused, not unpickled
    prefix = save(tmp_path)
    np.savez(prefix + ".npz", **{leaf["key"]: np.array([object()], dtype=object)
                                 for leaf in read_manifest(prefix)["leaves"]})
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(prefix)


def test_write_npz_bytes_depend_only_on_the_arrays(tmp_path):
    arrays = {"J": np.arange(6, dtype=np.float32).reshape(2, 3), "L": np.ones((2, 3), np.float32)}
    write_npz(str(tmp_path / "a.npz"), arrays)
    write_npz(str(tmp_path / "b.npz"), {k: v.copy() for k, v in arrays.items()})
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    with np.load(tmp_path / "a.npz") as z:
        np.testing.assert_array_equal(z["J"], arrays["J"])


def tree_in(real, index):
    """The tree of a run in a precision: ``real`` / ``index`` leaves next to uint32 key data and bools."""
    return Outer(
        blocks={"high": Inner(jnp.arange(6, dtype=real).reshape(3, 2), jnp.full((3,), 40.0, real)),
                "low": (jnp.array([True, False, True]), jnp.zeros((3, 0, 1), real)),
                "count": jnp.array([1, 2, 3], index)},
        key=jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(0), i))(jnp.arange(3, dtype=jnp.uint32)),
        t=np.int64(7),
    )


def test_64_bit_leaves_round_trip_and_a_32_bit_template_refuses_them(tmp_path, x64):
    tree64 = tree_in(jnp.float64, jnp.int64)
    settings64 = {**SETTINGS, "precision": "float64"}
    prefix = save(tmp_path, tree64, settings=settings64)
    dtypes = {leaf["key"]: leaf["dtype"] for leaf in read_manifest(prefix)["leaves"]}
    assert dtypes[".blocks['high'].W"] == "float64" and dtypes[".blocks['count']"] == "int64"
    ck = load_checkpoint(prefix, template=tree64, campaign="h-pgpe-small", settings=settings64)
    assert_trees_equal(ck.tree, tree64)
    with pytest.raises(CheckpointError, match=r"other settings \(precision: checkpoint 'float64', now 'float32'\)"):
        load_checkpoint(prefix, tree64, settings={**SETTINGS, "precision": "float32"})
    with pytest.raises(CheckpointError, match=r"is int64\[3\], this program expects int32\[3\]"):
        load_checkpoint(prefix, tree_in(jnp.float32, jnp.int32))  # a 32-bit program's state
