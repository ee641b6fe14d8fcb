"""Sweep results on disk: HDF5 (NeXus NXdata, every fixed parameter) or CSV, both resumable.

HDF5 layout::

    /entry                      NXentry, default = settling
      settling/                 NXdata: signal settling_time_s, axes = the grid parameters
        settling_time_s         (n1[, n2]) s, NaN where not settled or not computed
        status                  int8: 0 pending, 1 settled, 2 not settled, 3 failed
        stick_slip_switches     int64 (-1 where not computed)
        damper_dissipation_share  fraction of the dissipated energy the damper took
        <axis name>             (n) SI, with units
      distribution/             NXdata (a sweep under uncertainty, --over): per point min_s,
                                median_s, p90_s, max_s (inf: never settled), not_settled_share
                                and worst_<name>, each uncertain quantity in the worst sample
      parameters/               NXparameters: every parameter (the axes' at their base value)
      sweep/                    NXcollection: spec (JSON), model, release, band, duration, the
                                --parameters file and its estimate (JSON), the uncertainty
                                (JSON: ranges, draws, seed; "" in a plain sweep), ...

CSV: a first line ``# cdpr-bench sweep {spec JSON}``, then one row per point (with the
distribution's columns under uncertainty). A file written before sweeps under uncertainty were
kept has no ``uncertainty``: it reads as a plain sweep.
Files are made in memory, written under a temporary name and renamed over their claim
(``app.outputs.ClaimedFile``), so a file is always whole and never replaces another.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from analysis import Parameters
from analysis.distribution_sweep import DistributionSweep
from analysis.grid import GridAxis, GridError
from analysis.settling_distribution import PERCENTILES, RELEASE, STATISTICS, Uncertainty
from analysis.sweep import PointStatus, SweepResult, SweepSpec
from analysis.uncertainty import MAX_SAMPLES, IdentifiedValues, identified_from_summary
from app import __version__
from app.outputs import ClaimedFile

CSV_MARK = "# cdpr-bench sweep "
SUFFIXES = {".h5": "hdf5", ".hdf5": "hdf5", ".nxs": "hdf5", ".csv": "csv"}
STATUS_TEXT = {s: s.name.lower().replace("_", " ") for s in PointStatus}
JSON_ATTRIBUTES = ("spec", "parameters_estimate", "uncertainty")
"""Metadata kept as JSON text in the HDF5 file's attributes."""
ESTIMATE_KEYS = ("parameters", "correlation", "uncertain", "samples")


@dataclass(frozen=True)
class ParametersGiven:
    """What ``--parameters`` gave a sweep, kept in its file so that a resume has it too: the
    file's name, its estimate as given (None in a file written before estimates were kept),
    the names the sweep leaves uncertain (neither set nor varied) and the draws of the best
    point's interval."""

    file: str
    estimate: IdentifiedValues | None = None
    uncertain: tuple[str, ...] = ()
    samples: int = 0

    @property
    def identified(self) -> IdentifiedValues | None:
        """The estimate of the uncertain names only (None without an estimate)."""
        if self.estimate is None:
            return None
        return self.estimate.without([n for n in self.estimate.names if n not in self.uncertain])

    def same_estimate(self, other: IdentifiedValues) -> bool:
        """``other`` is the estimate kept here, to the last digit."""
        mine = self.estimate
        return (mine is not None and mine.names == other.names
                and np.array_equal(mine.values, other.values)
                and np.array_equal(mine.stderr, other.stderr)
                and np.array_equal(mine.correlation, other.correlation))


def format_of(path: Path) -> str | None:
    return SUFFIXES.get(path.suffix.lower())


def write_sweep(file: ClaimedFile, result: SweepResult | DistributionSweep,
                given: ParametersGiven | None = None) -> Path:
    """Write ``result`` (a plain sweep, or one under uncertainty: its nominal sweep and its
    distributions) into the claimed ``file`` (format by suffix), whole, with what
    ``--parameters`` gave. The file is made in memory first, so a full disk is one OSError at
    the write and the claimed file stays as it was."""
    if format_of(file.path) == "csv":
        data = _csv_bytes(result, given)
    else:
        data = _hdf5_bytes(result, given)
    return file.write(data)


def read_sweep(path: Path) -> tuple[SweepResult | DistributionSweep, ParametersGiven | None]:
    """A sweep file's result (pending points PENDING; a DistributionSweep when the file holds
    an uncertainty) and what ``--parameters`` gave it. The whole file is checked (a hand-edited
    one too): anything but a sweep this program could have written is a ValueError or KeyError
    naming what is wrong, and nothing is computed from it."""
    try:
        if format_of(path) == "csv":
            return _read_csv(path)
        return _read_hdf5(path)
    except TypeError as err:  # a value of another type where the format has one (h5py, json)
        raise ValueError(str(err)) from err
    except GridError as err:  # an uncertainty's range out of its bounds
        raise ValueError(str(err)) from err


def _nominal(result: SweepResult | DistributionSweep) -> SweepResult:
    return result.nominal if isinstance(result, DistributionSweep) else result


def _distribution_columns(result: SweepResult | DistributionSweep) -> dict[str, np.ndarray]:
    """The distribution's arrays by their dataset (or column) name; none in a plain sweep."""
    if not isinstance(result, DistributionSweep):
        return {}
    out = {f"{s}_s": result.statistics[s] for s in STATISTICS}
    out["not_settled_share"] = result.not_settled
    out.update({f"worst_{n}": v for n, v in result.worst.items()})
    return out


def _elapsed(value: object) -> float:
    """The computing time a file keeps (s; 0 where it keeps none): a resume adds to it."""
    if value is None:
        return 0.0
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not (
            math.isfinite(value) and value >= 0):
        raise ValueError(f"elapsed_s {value!r}: not a time in seconds")
    return float(value)


def _distribution(nominal: SweepResult, uncertainty: object, samples: object,
                  column: Callable[[str], np.ndarray]) -> SweepResult | DistributionSweep:
    """The file's result: ``nominal`` alone without an ``uncertainty`` (metadata), else with
    the distribution's arrays (``column(name)``, checked: shape, numbers, order), each point
    over the ``samples`` its uncertainty makes (an edited ``n`` or ``draws`` would mix
    distributions of other sizes at a resume)."""
    if uncertainty is None or uncertainty == "":
        return nominal
    u = Uncertainty.from_dict(uncertainty)
    if isinstance(samples, np.integer):
        samples = int(samples)
    if samples != u.size or isinstance(samples, bool):
        raise ValueError(f"samples {samples!r}: the uncertainty's ranges and draws make "
                         f"{u.size} a point")
    shape = nominal.spec.shape
    computed = nominal.status != PointStatus.PENDING

    def array(name: str) -> np.ndarray:
        values = np.array(column(name), dtype=float)  # its own: a resume fills it
        if values.shape != shape or np.isnan(values[computed]).any():
            raise ValueError(f"{name}: not a number at each of the {nominal.spec.size} points "
                             "computed")
        return values

    statistics = {s: array(f"{s}_s") for s in STATISTICS}
    ordered = np.stack([statistics[s] for s in STATISTICS])
    if (ordered < 0).any() or (ordered[1:] < ordered[:-1]).any():
        raise ValueError("the distribution's statistics are not min <= median <= p90 <= max "
                         "(s) at every point")
    share = array("not_settled_share")
    if ((share < 0) | (share > 1)).any():
        raise ValueError("not_settled_share: not a share from 0 to 1")
    _check_never_settled(statistics, share, computed, u.size)
    worst = {n: array(f"worst_{n}") for n in u.names}
    return DistributionSweep(nominal, u, statistics, share, worst)


def _check_never_settled(statistics: dict[str, np.ndarray], share: np.ndarray,
                         computed: np.ndarray, n: int) -> None:
    """At each point computed, ``share`` is a count of ``n`` samples never settled (inf), and
    a statistic is infinite exactly when that count reaches numpy's linear percentile (the
    sample at ceil(q (n - 1)) of the sorted times involved is inf)."""
    count = share[computed] * n
    never = np.round(count)
    if (np.abs(count - never) > 1e-9 * n).any():
        raise ValueError(f"not_settled_share: not a count of the {n} samples at every point")
    for s in STATISTICS:
        first_involved = math.ceil(PERCENTILES[s] / 100.0 * (n - 1))
        infinite = never >= n - first_involved
        if (np.isinf(statistics[s][computed]) != infinite).any():
            raise ValueError(f"{s}_s: infinite (never settled) where not_settled_share does not "
                             f"make it so, or finite where it does ({n} samples)")


def _source(value: object) -> str | None:
    if value is None or value == "":
        return None
    if not isinstance(value, str):
        raise ValueError(f"parameters_file {value!r}: not a file name")
    return value


def _given(spec: SweepSpec, file: object, estimate: object) -> ParametersGiven | None:
    """The ``parameters_file`` and ``parameters_estimate`` of a file's metadata, checked."""
    source = _source(file)
    if estimate is None or estimate == "":
        return None if source is None else ParametersGiven(source)
    if source is None:
        raise ValueError("parameters_estimate without a parameters_file")
    if not isinstance(estimate, dict) or set(estimate) != set(ESTIMATE_KEYS):
        raise ValueError(f"parameters_estimate: not an object of {', '.join(ESTIMATE_KEYS)}")
    identified = identified_from_summary(estimate)
    uncertain, samples = estimate["uncertain"], estimate["samples"]
    if not (isinstance(uncertain, list) and set(uncertain) <= set(identified.names)):
        raise ValueError(f"parameters_estimate uncertain {uncertain!r}: not a list of the "
                         f"estimate's names ({', '.join(identified.names)})")
    if not (isinstance(samples, int) and not isinstance(samples, bool)
            and 10 <= samples <= MAX_SAMPLES):
        raise ValueError(f"parameters_estimate samples {samples!r}: not a count from 10 to "
                         f"{MAX_SAMPLES}")
    for name, value in zip(identified.names, identified.values.tolist(), strict=True):
        if name in uncertain and value != getattr(spec.base, name):
            raise ValueError(f"parameters_estimate {name} = {value:g} is not the spec's "
                             f"{name} = {getattr(spec.base, name):g}")
    return ParametersGiven(source, identified, tuple(uncertain), samples)


def _estimate(given: ParametersGiven | None) -> dict[str, object] | None:
    if given is None or given.estimate is None:
        return None
    e = given.estimate
    return {"parameters": {n: {"value": v, "stderr": s} for n, v, s
                           in zip(e.names, e.values.tolist(), e.stderr.tolist(), strict=True)},
            "correlation": {"names": list(e.names), "matrix": e.correlation.tolist()},
            "uncertain": list(given.uncertain), "samples": given.samples}


def _unit(column: str) -> str:
    """The unit of a distribution's column (``worst_z0``: the release, m)."""
    if column == "not_settled_share":
        return "1"
    if column.startswith("worst_"):
        name = column.removeprefix("worst_")
        return "m" if name == RELEASE else Parameters.unit(name)
    return "s"


def _meta(result: SweepResult | DistributionSweep, given: ParametersGiven | None
          ) -> dict[str, object]:
    nominal = _nominal(result)
    return {"spec": nominal.spec.as_dict(), "software_version": __version__,
            "parameters_file": None if given is None else given.file,
            "parameters_estimate": _estimate(given),
            "uncertainty": (result.uncertainty.as_dict()
                            if isinstance(result, DistributionSweep) else None),
            "samples": (result.uncertainty.size
                        if isinstance(result, DistributionSweep) else None),
            "complete": nominal.complete, "elapsed_s": nominal.elapsed_s}


def _hdf5_bytes(whole: SweepResult | DistributionSweep, given: ParametersGiven | None) -> bytes:
    result = _nominal(whole)
    spec = result.spec
    image = io.BytesIO()
    with h5py.File(image, "w") as f:
        f.attrs.update(default="entry", creator=f"cdpr-bench {__version__}")
        entry = f.create_group("entry")
        entry.attrs.update(NX_class="NXentry", default="settling")
        entry["title"] = (f"{spec.model.value} settling time over "
                          + " x ".join(a.name for a in spec.axes))
        data = entry.create_group("settling")
        names = [a.name for a in spec.axes]
        data.attrs.update(NX_class="NXdata", signal="settling_time_s", axes=names,
                          auxiliary_signals=["damper_dissipation_share"])
        for k, axis in enumerate(spec.axes):
            data.attrs[f"{axis.name}_indices"] = k
            d = data.create_dataset(axis.name, data=axis.values)
            d.attrs.update(units=Parameters.unit(axis.name),
                           long_name=f"{axis.name} ({Parameters.description(axis.name)})",
                           spacing="logarithmic" if axis.log else "linear")
        d = data.create_dataset("settling_time_s", data=result.settling_time_s)
        d.attrs.update(units="s", long_name=f"settling time, band {spec.band:g} of |z1(0)|")
        d = data.create_dataset("status", data=result.status)
        d.attrs["codes"] = json.dumps({int(s): t for s, t in STATUS_TEXT.items()})
        data.create_dataset("stick_slip_switches", data=result.switches)
        d = data.create_dataset("damper_dissipation_share", data=result.damper_share)
        d.attrs.update(units="1", long_name="share of the dissipated energy taken by the damper")
        columns = _distribution_columns(whole)
        if columns:
            dist = entry.create_group("distribution")
            dist.attrs.update(NX_class="NXdata", signal="p90_s", axes=names)
            for k, axis in enumerate(spec.axes):
                dist.attrs[f"{axis.name}_indices"] = k
                dist[axis.name] = data[axis.name]  # a hard link: one copy of the axis
            for name, values in columns.items():
                dist.create_dataset(name, data=values).attrs["units"] = _unit(name)
        params = entry.create_group("parameters")
        params.attrs["NX_class"] = "NXparameters"
        for name, value in spec.base.as_dict().items():
            d = params.create_dataset(name, data=value)
            d.attrs.update(units=Parameters.unit(name), description=Parameters.description(name),
                           varied=name in names)
        sweep = entry.create_group("sweep")
        sweep.attrs["NX_class"] = "NXcollection"
        for key, value in _meta(whole, given).items():
            sweep.attrs[key] = json.dumps(value) if key in JSON_ATTRIBUTES else (
                "" if value is None else value)
        sweep["model"] = spec.model.value
        sweep["z1_0"] = spec.z1_0
        sweep["z1_0"].attrs["units"] = "m"
        sweep["band"] = spec.band
        sweep["duration"] = spec.duration
        sweep["duration"].attrs["units"] = "s"
        sweep["rate"] = spec.rate
        sweep["rate"].attrs["units"] = "Hz"
    return image.getvalue()


def _read_hdf5(path: Path) -> tuple[SweepResult | DistributionSweep, ParametersGiven | None]:
    with h5py.File(path, "r") as f:
        sweep = f["entry/sweep"]
        spec = SweepSpec.from_dict(json.loads(sweep.attrs["spec"]))
        data = f["entry/settling"]
        result = SweepResult(spec, data["settling_time_s"][()], data["status"][()],
                             data["stick_slip_switches"][()], data["damper_dissipation_share"][()],
                             _elapsed(sweep.attrs.get("elapsed_s")))
        estimate = sweep.attrs.get("parameters_estimate")
        given = _given(spec, sweep.attrs.get("parameters_file"),
                       None if estimate is None else json.loads(estimate))
        for axis in spec.axes:
            _check_axis(axis, data[axis.name][()])
        uncertainty = sweep.attrs.get("uncertainty")
        whole = _distribution(result, uncertainty if uncertainty in (None, "") else
                              json.loads(uncertainty), sweep.attrs.get("samples"),
                              lambda n: f["entry/distribution"][n][()])
    return whole, given


def _check_axis(axis: GridAxis, values: np.ndarray) -> None:
    """The axis values stored beside the data are the spec's (a spec edited alone is not)."""
    if values.shape != (axis.n,) or not np.allclose(values, axis.values, rtol=1e-12, atol=0.0):
        raise ValueError(f"the {axis.name} values stored are not those of the spec's axis "
                         f"{axis.start:g}:{axis.stop:g}:{axis.n}")


def _csv_bytes(whole: SweepResult | DistributionSweep, given: ParametersGiven | None) -> bytes:
    import pandas as pd

    result = _nominal(whole)
    spec = result.spec
    grids = np.meshgrid(*[a.values for a in spec.axes], indexing="ij")
    columns = {a.name: g.ravel() for a, g in zip(spec.axes, grids, strict=True)}
    columns.update(
        settling_time_s=result.settling_time_s.ravel(),
        status=[STATUS_TEXT[PointStatus(s)] for s in result.status.ravel()],
        stick_slip_switches=result.switches.ravel(),
        damper_dissipation_share=result.damper_share.ravel(),
    )
    columns.update({n: v.ravel() for n, v in _distribution_columns(whole).items()})
    out = io.StringIO(newline="")
    out.write(CSV_MARK + json.dumps(_meta(whole, given)) + "\n")
    pd.DataFrame(columns).to_csv(out, index=False, float_format="%.17g")
    return out.getvalue().encode("utf-8")


def _read_csv(path: Path) -> tuple[SweepResult | DistributionSweep, ParametersGiven | None]:
    import pandas as pd

    with path.open(encoding="utf-8") as f:
        first = f.readline()
        if not first.startswith(CSV_MARK):
            raise ValueError("not a cdpr-bench sweep CSV (no header line)")
        meta = json.loads(first[len(CSV_MARK):])
        table = pd.read_csv(f)
    if not isinstance(meta, dict):
        raise ValueError("the header line is not a JSON object")
    spec = SweepSpec.from_dict(meta["spec"])
    codes = {t: int(s) for s, t in STATUS_TEXT.items()}
    if len(table) != spec.size:
        raise ValueError(f"{len(table)} rows for a grid of {spec.size} points")
    unknown = sorted(set(table["status"].astype(str)) - set(codes))
    if unknown:
        raise ValueError(f"status {unknown[0]!r}: not one of {', '.join(codes)}")
    grids = np.meshgrid(*[a.values for a in spec.axes], indexing="ij")
    for axis, grid in zip(spec.axes, grids, strict=True):
        column = pd.to_numeric(table[axis.name], errors="coerce").to_numpy(float)
        if not np.allclose(column, grid.ravel(), rtol=1e-12, atol=0.0):
            raise ValueError(f"the {axis.name} column is not the spec's axis "
                             f"{axis.start:g}:{axis.stop:g}:{axis.n}")
    result = SweepResult(
        spec, table["settling_time_s"].to_numpy(float).reshape(spec.shape),
        table["status"].map(codes).to_numpy(np.int8).reshape(spec.shape),
        table["stick_slip_switches"].to_numpy(np.int64).reshape(spec.shape),
        table["damper_dissipation_share"].to_numpy(float).reshape(spec.shape),
        _elapsed(meta.get("elapsed_s")),
    )
    given = _given(spec, meta.get("parameters_file"), meta.get("parameters_estimate"))
    whole = _distribution(result, meta.get("uncertainty"), meta.get("samples"),
                          lambda n: pd.to_numeric(table[n], errors="coerce").to_numpy(float)
                          .reshape(spec.shape))
    return whole, given
