"""Results where scientific-Python users work (issue 28): every file kind opens in xarray
(h5netcdf, the real libraries) with named dimensions, coordinates and units; ``open_results``
gives one labelled dataset; ``align export`` writes tidy tables and netCDF with the file's numbers;
files written before the dimension scales (tests/data/format1) still read everywhere."""

from __future__ import annotations

import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest
import xarray as xr

import insalign
from insalign.analysis.dataset import MissingExtra
from insalign.analysis.export import export_results
from insalign.core.schema import BY_NAME, dimensions, run_axes, stats_axes
from insalign.core.states import layout_from_names
from insalign.io.store import ResultsError

from .bad_inputs import align_command
from .conftest import make_scenario

OLD = Path(__file__).parent / "data" / "format1"
SMALL = {"duration_s": 4.0, "monte_carlo": {"runs": 3, "seed": 7}, "output": {"record_every": 20}}


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """One small file of each kind the project writes (Monte Carlo with the magnetometer and
    ``summary --write``'s group, covariance, an IMU log and the recorded result of processing it)."""
    from insalign.analysis.results import analyse
    from insalign.analysis.summary import consistency_datasets, summarize
    from insalign.engine.covariance import plan_cases, run_cases
    from insalign.engine.montecarlo import run_monte_carlo
    from insalign.engine.process import process
    from insalign.io.imu_export import simulate_recording, write_recording
    from insalign.io.logs import read_log
    from insalign.io.store import open_results as open_h5
    from insalign.io.summary_store import write_summary
    from insalign.scenario.plan import make_plan

    d = tmp_path_factory.mktemp("kinds")
    out = {k: d / f"{k}.h5" for k in ("montecarlo", "covariance", "imu", "recorded")}
    mc = make_scenario(magnetometer={"enabled": True}, **SMALL)
    run_monte_carlo(mc, out["montecarlo"], n_jobs=1, progress=False)
    with open_h5(out["montecarlo"]) as f:
        an = analyse(f)
    write_summary(out["montecarlo"], summarize(an), an.n_runs, consistency_datasets(an))
    run_cases(plan_cases(make_scenario(**SMALL), out["covariance"]))
    ekf = make_scenario(filter={"kind": "ekf"}, **{**SMALL, "monte_carlo": {"runs": 1}})
    write_recording(out["imu"], simulate_recording(make_plan(ekf), 14.0))
    process(read_log(out["imu"]), ekf, out["recorded"])
    return out


#: The groups of each kind a netCDF reader opens.
GROUPS = {"montecarlo": [None, "runs", "stats", "stats/consistency", "site"], "covariance": [None, "stats", "site"],
          "recorded": [None, "runs", "stats", "site"], "imu": ["imu", "truth", "spec", "site"]}


def _open(path: Path, group: str | None) -> xr.Dataset:
    with warnings.catch_warnings():
        warnings.simplefilter("error")         # h5netcdf warns when it has to invent phony dimensions
        return xr.open_dataset(path, group=group, engine="h5netcdf").load()


@pytest.mark.parametrize(("kind", "group"), [(k, g) for k, gs in GROUPS.items() for g in gs])
def test_every_file_kind_opens_in_xarray_with_named_dimensions(files, kind, group):
    path = files[kind]
    ds = _open(path, group)
    assert ds.variables, f"{kind} {group}: nothing"
    with h5py.File(path) as f:
        g = f[group] if group else f
        for name, v in ds.variables.items():
            assert not any(d.startswith("phony_dim") for d in v.dims), (name, v.dims)
            for d in v.dims:                               # every dimension has its coordinate
                assert d in ds.coords and ds[d].size == ds.sizes[d], (name, d)
            stored = g[name].asstr()[...].astype(str) if g[name].dtype.kind == "O" else g[name][...]
            assert np.array_equal(v.values, stored, equal_nan=stored.dtype.kind == "f"), name
        if "time_s" in ds.coords:
            times = f["imu/time_s"] if kind == "imu" else f["time_s"]
            assert np.array_equal(ds["time_s"].values, times[...])
            assert ds["time_s"].attrs["units"] == "s"
        if "state" in ds.coords:
            layout = layout_from_names(f.attrs["state_names"])
            assert list(ds["state"].values) == list(layout.names)
            assert list(ds["state_unit"].values) == [gr.si_unit for gr in layout.groups for _ in gr.names]
    if group in ("runs", "stats"):
        axes = run_axes() if group == "runs" else stats_axes()
        for name, v in ds.data_vars.items():
            assert v.dims == dimensions(axes[name]), name
            base = name if group == "runs" else name.rsplit("_", 1)[0].removeprefix("a")
            if base in BY_NAME and group == "runs":
                assert v.attrs["units"] == BY_NAME[base].unit, name


def test_meas_and_calibration_axes_are_labelled(files):
    ds = _open(files["montecarlo"], "runs")
    assert list(ds["meas"].values) == ["velocity_N", "velocity_E", "velocity_D",
                                       "magnetometer_N", "magnetometer_E", "magnetometer_D"]
    assert list(ds["meas_unit"].values) == ["m/s"] * 3 + ["nT"] * 3
    rec = _open(files["recorded"], "runs")
    assert rec["calibration"].dims == ("run", "time_s", "calib")
    assert list(rec["calib_unit"].values) == ["m/s^2"] * 3 + ["rad/s"] * 3
    assert rec["P0"].dims == ("run", "state", "state_col")


KINDS = ["montecarlo", "covariance", "recorded"]


def _sources(kind: str, files) -> list[Path]:
    return [files[kind], OLD / f"{kind}.h5"]


@pytest.mark.parametrize("kind", KINDS)
def test_open_results_gives_the_files_numbers_labelled(files, kind):
    """New and format-1 files (no dimension scales) alike."""
    for path in _sources(kind, files):
        ds = insalign.open_results(path)
        with h5py.File(path) as f:
            assert ds.attrs["mode"] == f.attrs["mode"] and ds.attrs["name"] == f.attrs["name"]
            assert np.array_equal(ds["time_s"].values, f["time_s"][...])
            layout = layout_from_names(f.attrs["state_names"])
            assert list(ds["state_unit"].values) == [gr.si_unit for gr in layout.groups for _ in gr.names]
            stored = [name for name in stats_axes() if name in f["stats"]]
            assert stored
            for name in stored:
                assert np.array_equal(ds[name].values, f["stats"][name][...], equal_nan=True), name
            if kind == "covariance":
                assert "run" not in ds.dims
                continue
            assert ds.sizes["run"] == f["runs/done"].shape[0]
            for name in ("error_post", "sigma_post", "innovation", "P0", "nees_post"):
                assert np.array_equal(ds[name].values, f["runs"][name][...], equal_nan=True), name
            assert ds["error_post"].dims == ("run", "time_s", "state")
            if kind == "recorded":
                assert ds["estimate_post"].dims == ("run", "time_s", "state")
                assert ds["attitude_post"].dims == ("run", "time_s", "euler")


def test_open_results_reads_chosen_runs(files):
    ds = insalign.open_results(files["montecarlo"], runs=[2, 0])
    with h5py.File(files["montecarlo"]) as f:
        assert list(ds["run"].values) == [0, 2]
        assert np.array_equal(ds["error_post"].sel(run=2).values, f["runs/error_post"][2])
    assert "error_post" not in insalign.open_results(files["montecarlo"], runs=[])


def test_open_results_refuses_an_imu_log_and_a_json_saying_how_to_read_them(files, tmp_path):
    with pytest.raises(ResultsError, match="group='imu'"):
        insalign.open_results(files["imu"])
    (tmp_path / "observability.json").write_text('{"rank": 10}')
    with pytest.raises(ResultsError, match="json.load"):
        insalign.open_results(tmp_path / "observability.json")


def _align(*argv, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(align_command() + [str(a) for a in argv], cwd=cwd, capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("kind", KINDS)
def test_netcdf_round_trip_gives_the_same_numbers(files, kind, tmp_path):
    """HDF5 → ``align export --to netcdf`` → xarray: every runs/ and stats/ array, bit for bit."""
    nc = tmp_path / f"{kind}.nc"
    r = _align("export", files[kind], "--to", "netcdf", "-o", nc, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    back = xr.open_dataset(nc, engine="h5netcdf").load()
    assert back.identical(insalign.open_results(files[kind]))
    with h5py.File(files[kind]) as f:
        for group in ("runs", "stats"):
            for name, arr in f.get(group, {}).items():
                if isinstance(arr, h5py.Dataset) and arr.dtype.kind in "fib":
                    assert np.array_equal(back[name].values, arr[...], equal_nan=True), name
        assert back.attrs["config_yaml"] == f.attrs["config_yaml"]


def test_tidy_tables_hold_one_row_per_run_state_record(files, tmp_path):
    path = files["montecarlo"]
    with h5py.File(path) as f:
        err, sig = f["runs/error_post"][...], f["runs/sigma_post"][...]
        t, names = f["time_s"][...], [s.decode() for s in f.attrs["state_names"]]
        mean = f["stats/error_post_mean"][...]
    N, K, n = err.shape
    tables = {}
    for to, what in (("parquet", "history"), ("csv", "final"), ("csv", "stats")):
        out = tmp_path / f"t.{what}.{to}"
        if to == "parquet":                                  # the command once, the library for the rest
            r = _align("export", path, "--to", to, "--what", what, "-o", out, cwd=tmp_path)
            assert r.returncode == 0, r.stderr
        else:
            export_results(path, out, to, what)
        tables[what] = pd.read_parquet(out) if to == "parquet" else pd.read_csv(out)
    h = tables["history"]
    assert len(h) == N * K * n and list(h.columns[:5]) == ["run", "time_s", "state", "state_unit", "state_group"]
    assert not h.duplicated(["run", "time_s", "state"]).any()
    pick = h.sample(20, random_state=1)
    for _, row in pick.iterrows():
        k, i = int(np.flatnonzero(t == row.time_s)[0]), names.index(row.state)
        assert row.error_post == err[int(row.run), k, i] and row.sigma_post == sig[int(row.run), k, i]
    fin = tables["final"]
    assert len(fin) == N * n and (fin.time_s == t[-1]).all()
    assert np.array_equal(fin.error_post.values.reshape(N, n), err[:, -1])    # csv %.17g: exact
    st = tables["stats"]
    assert len(st) == K * n
    assert np.array_equal(st.error_post_mean.values.reshape(K, n), mean)


def test_a_covariance_file_exports_its_sigma_table(files, tmp_path):
    out = tmp_path / "c.csv"
    r = _align("export", files["covariance"], "--to", "csv", "--what", "stats", "-o", out, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    with h5py.File(files["covariance"]) as f:
        post = f["stats/sigma_post_mean"][...]
    assert np.array_equal(pd.read_csv(out).sigma_post_mean.values.reshape(post.shape), post)


def test_without_xarray_the_error_is_one_line_naming_the_extra(files, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "xarray", None)          # import xarray → ImportError
    with pytest.raises(MissingExtra, match=r"needs xarray, which is not installed: pip install 'insalign\[xarray\]'"):
        insalign.open_results(files["montecarlo"])
    code = ("import sys; sys.modules['xarray'] = None; from insalign.cli import main; "
            f"sys.exit(main(['export', {str(files['montecarlo'])!r}, '--to', 'csv', '-o', 'x.csv']))")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "insalign[xarray]" in r.stderr, r.stderr
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.parametrize("kind", KINDS)
def test_format1_files_still_read_in_summary_and_plot(kind, tmp_path):
    old = tmp_path / f"{kind}.h5"
    shutil.copy(OLD / f"{kind}.h5", old)
    before = old.read_bytes()
    r = _align("summary", old, "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = _align("plot", old, "--out", tmp_path / "fig", "--format", "png", "--dpi", "30", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert list((tmp_path / "fig").glob("*.png"))
    assert old.read_bytes() == before


def test_format1_file_still_reads_in_the_report(tmp_path):
    d = tmp_path / "res"
    d.mkdir()
    shutil.copy(OLD / "montecarlo.h5", d / "montecarlo.h5")
    r = _align("report", d, "--dpi", "30", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "montecarlo" in (d / "report.md").read_text()


def test_a_table_written_run_block_by_run_block_is_the_same_table(files, tmp_path):
    """Bounded memory: one run per block (budget 1 byte) gives the same rows as one block."""
    path = files["montecarlo"]
    steps: list[str] = []
    for to in ("csv", "parquet"):
        whole, blocks = tmp_path / f"whole.{to}", tmp_path / f"blocks.{to}"
        export_results(path, whole, to, "history")
        export_results(path, blocks, to, "history", budget=1, progress=steps.append)
        read = pd.read_csv if to == "csv" else pd.read_parquet
        pd.testing.assert_frame_equal(read(whole), read(blocks))
    with h5py.File(path) as f:
        assert len(steps) == 2 * int(np.count_nonzero(f["runs/done"][...]))


def test_a_netcdf_export_larger_than_half_the_free_memory_is_refused(files, tmp_path, monkeypatch):
    import insalign.analysis.export as export

    monkeypatch.setattr(export, "available_memory", lambda: 1000)
    with pytest.raises(ResultsError, match="more than half the free memory"):
        export.export_results(files["montecarlo"], tmp_path / "x.nc", "netcdf")
    assert not list(tmp_path.iterdir())


def test_open_results_reads_the_runs_only_when_asked(files, tmp_path):
    """The runs/ arrays stay in the file until used: a copy of the file opened, then its runs
    overwritten, shows the new numbers (and the statistics, read at once, the old ones)."""
    path = tmp_path / "copy.h5"
    shutil.copy(files["montecarlo"], path)
    ds = insalign.open_results(path)
    mean_before = ds["error_post_mean"].values.copy()
    with h5py.File(path, "r+") as f:
        f["runs/error_post"][1] = 7.0
        f["stats/error_post_mean"][...] = 0.0
    assert (ds["error_post"].sel(run=1).values == 7.0).all()
    assert np.array_equal(ds["error_post_mean"].values, mean_before)
    assert ds.isel(run=[0, 2])["error_post"].load().notnull().all()


@pytest.mark.parametrize("kind", KINDS)
def test_every_variable_of_open_results_has_cf_units_and_long_name(files, kind):
    """Units from the schema and the layout, per state where the states differ; ``innovation`` names
    only the measurements the file has (the Monte Carlo file has the magnetometer, the recorded not)."""
    for path in _sources(kind, files):
        ds = insalign.open_results(path)
        for name, v in ds.variables.items():
            assert v.attrs.get("long_name"), (path.name, name)
            if name in ds.data_vars or v.dtype.kind in "fiu":
                assert isinstance(v.attrs.get("units"), str) and v.attrs["units"], (path.name, name)
                assert "SI per state" not in v.attrs["units"] and v.attrs["units"] not in ("SI", "m/s; nT"), name
        layout = layout_from_names(ds.attrs["state_names"])
        per_state = "; ".join(f"{g.name}: {g.si_unit}" for g in layout.groups)
        assert ds["sigma_post_mean"].attrs["units"] == f"{per_state} (per component: coordinate state_unit)"
        assert ds["P_post_final"].attrs["units"].endswith(per_state + " (per component: coordinate state_unit)")
        assert ds["site_gravity_mps2"].attrs["units"] == "m/s^2" and ds["site_latitude_rad"].attrs["units"] == "rad"
        if "anees_post" in ds:
            assert ds["anees_post"].attrs["units"] == "1"
        if "innovation" in ds:
            mag = bool(ds.attrs["magnetometer"])
            assert ds["innovation"].attrs["units"] == ("velocity: m/s; magnetometer: nT (per component: coordinate "
                                                       "meas_unit)" if mag else "m/s"), path
        if "calibration" in ds:
            assert ds["calibration"].attrs["units"].startswith("bias: m/s^2; drift: rad/s")
        if kind == "montecarlo" and path == files[kind]:
            assert ds["consistency_inside_3sigma_fraction"].attrs["units"] == "1"
            assert ds.attrs["magnetometer"] == 1


def test_open_results_refuses_a_broken_file_in_one_line_naming_it(files, tmp_path):
    """The store's one check: the format attribute without the content, a truncated copy, a damaged
    chunk (read lazily: refused when read), a directory."""
    empty = tmp_path / "empty.h5"
    with h5py.File(empty, "w") as f:
        f.attrs["format"] = "insalign-results"
    cut = tmp_path / "cut.h5"
    cut.write_bytes(files["montecarlo"].read_bytes()[:100_000])
    for path, words in ((empty, "incomplete results file: no state_names attribute"),
                        (cut, "truncated HDF5 file"), (tmp_path, "is a directory, expected a results file")):
        with pytest.raises(ResultsError) as e:
            insalign.open_results(path)
        assert str(e.value).startswith(f"{path}: {words}") and "\n" not in str(e.value)
    damaged = tmp_path / "damaged.h5"
    damaged.write_bytes(files["montecarlo"].read_bytes())
    with h5py.File(damaged, "r") as f:
        offset = f["runs/error_post"].id.get_chunk_info(0).byte_offset
    data = bytearray(damaged.read_bytes())
    data[offset + 10:offset + 60] = bytes(b ^ 0xFF for b in data[offset + 10:offset + 60])
    damaged.write_bytes(bytes(data))
    ds = insalign.open_results(damaged)
    with pytest.raises(ResultsError, match=f"^{damaged}: cannot read runs/error_post"):
        ds["error_post"].load()
