"""The workers' chunk encoder writes what HDF5's own filter pipeline would: the same filtered
bytes before deflate (the deflate streams themselves differ: ISA-L, not zlib, compresses)."""

from __future__ import annotations

import zlib

import h5py
import numpy as np
import pytest

from insalign.core.schema import run_axes
from insalign.engine.batch import run_batch
from insalign.io.store import RUN_CHUNK, ResultsWriter, encode_batch, fletcher32
from insalign.scenario.plan import make_plan

from .conftest import make_scenario


def test_fletcher32_matches_hdf5_on_odd_and_long_inputs(tmp_path):
    """HDF5 verifies the checksum on read: a chunk stored with ours reads back only if they agree."""
    rng = np.random.default_rng(3)
    for n in (1, 7, 720, 721, 10_001):                  # odd lengths, across the 360-word folding
        data = rng.integers(0, 256, n, dtype=np.uint8)
        with h5py.File(tmp_path / "f.h5", "w") as f:
            ds = f.create_dataset("x", shape=(n,), dtype="u1", chunks=(n,), fletcher32=True)
            ds.id.write_direct_chunk((0,), data.tobytes() + int(fletcher32(data)).to_bytes(4, "little"))
        with h5py.File(tmp_path / "f.h5") as f:
            assert np.array_equal(f["x"][...], data)
        with h5py.File(tmp_path / "f.h5", "w") as f:
            ds = f.create_dataset("x", shape=(n,), dtype="u1", chunks=(n,), fletcher32=True)
            bad = int(fletcher32(data)) ^ 1
            ds.id.write_direct_chunk((0,), data.tobytes() + bad.to_bytes(4, "little"))
        with h5py.File(tmp_path / "f.h5") as f, pytest.raises(OSError):
            f["x"][...]                                   # a wrong checksum is caught


@pytest.mark.parametrize("runs, duration_s, compression", [(40, 3.0, "gzip"), (40, 45.0, "gzip"),
                                                          (7, 3.0, None), (40, 3.0, None)])
def test_encoded_batches_give_the_file_hdf5_writes(tmp_path, runs, duration_s, compression):
    """Whole-chunk batches encoded in the worker vs the parent's ordinary writes: the same data
    and the same stored chunk bytes (45 s at record_every 1 spans two record chunks; 40 runs end
    in a padded edge chunk)."""
    plan = make_plan(make_scenario(duration_s=duration_s, monte_carlo={"runs": runs},
                                   output={"record_every": 1}))
    res = run_batch(plan, np.arange(runs))
    paths = {}
    for direct in (False, True):
        paths[direct] = tmp_path / f"{direct}.h5"
        with ResultsWriter(paths[direct], plan, compression=compression, engine="x") as w:
            if direct:
                for b0 in range(0, runs, RUN_CHUNK):
                    enc = encode_batch(res.rows(np.arange(b0, min(runs, b0 + RUN_CHUNK))), plan, compression)
                    assert enc is not None
                    w.write_batch(enc)
            else:
                w.write_batch(res)
            w.commit()
    with h5py.File(paths[False]) as a, h5py.File(paths[True]) as b:
        assert set(a["runs"]) == set(b["runs"])
        for name in [n for n in run_axes() if n in a["runs"]]:      # the data (not the coordinates)
            assert np.array_equal(a["runs"][name][...], b["runs"][name][...], equal_nan=True), name
            ds = a["runs"][name]
            if name in ("done", "failed_record"):
                continue
            last = (ds.shape[0] - 1) // ds.chunks[0] * ds.chunks[0]          # the edge chunk
            for offset in {(0,) * ds.ndim, (last,) + (0,) * (ds.ndim - 1)}:
                mask_a, raw_a = ds.id.read_direct_chunk(offset)
                mask_b, raw_b = b["runs"][name].id.read_direct_chunk(offset)
                assert mask_a == mask_b == 0
                if ds.compression == "gzip":      # shuffled bytes inside the deflate streams
                    raw_a, raw_b = zlib.decompress(raw_a[:-4]), zlib.decompress(raw_b[:-4])
                assert raw_a == raw_b, name


def test_a_batch_off_the_chunk_grid_is_left_to_the_parent():
    plan = make_plan(make_scenario(duration_s=1.0, monte_carlo={"runs": 40}))
    res = run_batch(plan, np.arange(3, 19))
    assert encode_batch(res, plan, "gzip") is None


def test_streamed_statistics_equal_the_statistics_of_the_stored_runs(tmp_path):
    """stats/ built from per-chunk moments while writing = recomputed from the file (bit for bit)
    and = the plain across-run mean and std (to rounding), with a failed run left out."""
    from insalign.engine.montecarlo import run_monte_carlo
    from insalign.io.store import write_statistics

    s = make_scenario(duration_s=2.0, monte_carlo={"runs": 37, "n_jobs": 2, "batch_size": 16},
                      output={"record_every": 5})
    path = run_monte_carlo(s, tmp_path / "s.h5", progress=False).path
    with h5py.File(path, "r+") as f:
        streamed = {k: f["stats"][k][...] for k in f["stats"]}
        n_runs = f["stats"].attrs["n_runs"]
        e = f["runs/error_post"][...]
        write_statistics(f)
        again = {k: f["stats"][k][...] for k in f["stats"]}
    assert n_runs == 37 and streamed.keys() == again.keys()
    for k in streamed:
        assert np.array_equal(streamed[k], again[k]), k
    scale = 1e-12 * np.abs(e).max(axis=(0, 1))                 # rounding of a sum of 37 terms
    assert np.all(np.abs(streamed["error_post_mean"] - e.mean(axis=0)) <= scale)
    assert np.all(np.abs(streamed["error_post_std"] - e.std(axis=0, ddof=1)) <= scale)
