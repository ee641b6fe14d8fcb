"""The catalogue's store: schema versions, several writer processes, failures that never fail
the command that made the recording."""

import multiprocessing
import sqlite3
from pathlib import Path

import pytest

from app.catalogue import store
from app.catalogue.hook import CatalogueWriter, catalogue_path
from app.catalogue.rows import Query, RecordingRow
from app.catalogue.store import (
    Catalogue,
    CatalogueError,
    DamagedCatalogueError,
    NewerCatalogueError,
)

ROOT = Path(__file__).parent.parent


def row(i: int, writer: int = 0) -> RecordingRow:
    return RecordingRow(path=f"/bench {writer}/run é/rep{i}.h5", size=1000 + i, mtime=float(i),
                        file_id=f"{writer}-{i}", kind="complete", validation="complete: ...",
                        model="tmd", protocol=f"p{i % 3}", parameters={"k_a": 10.0 + i % 4},
                        start_time=f"2026-03-{1 + i % 28:02d}T10:00:00.000+00:00",
                        verdict="pass")


def _write_rows(path: str, writer: int, n: int) -> None:
    for i in range(n):  # one transaction each: the most contention
        with Catalogue.open(path) as catalogue:
            catalogue.put_recordings([row(i, writer)])


def test_several_writer_processes_lose_no_row(tmp_path):
    path = tmp_path / "C.sqlite"
    writers, n = 4, 40
    context = multiprocessing.get_context("spawn")  # fresh processes, as separate benches
    processes = [context.Process(target=_write_rows, args=(str(path), w, n))
                 for w in range(writers)]
    for p in processes:
        p.start()
    for p in processes:
        p.join(timeout=120)
        assert p.exitcode == 0
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    db.close()
    with Catalogue.open(path) as catalogue:
        assert catalogue.count() == writers * n
        assert len(catalogue.recordings(Query(where=(("k_a", 11.0),)))) == writers * n // 4
    assert sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_queries_combine_filters(tmp_path):
    with Catalogue.open(tmp_path / "C.sqlite") as catalogue:
        catalogue.put_recordings(row(i) for i in range(60))
        catalogue.put_recordings([row(0)])  # the same path again: replaced, not doubled
        assert catalogue.count() == 60
        found = catalogue.recordings(Query(protocol="p1", where=(("k_a", 11.0),)))
        assert {r.path for r in found} == {row(i).path for i in range(60)
                                           if i % 3 == 1 and i % 4 == 1}
        assert all(r.parameters == {"k_a": 11.0} for r in found)
        newest = catalogue.recordings(Query(limit=1))[0]
        assert newest.start_time == max(row(i).start_time for i in range(60))


def test_an_older_catalogue_is_migrated_and_keeps_its_rows(tmp_path, monkeypatch):
    path = tmp_path / "C.sqlite"
    with Catalogue.open(path) as catalogue:
        catalogue.put_recordings([row(1)])
    monkeypatch.setattr(store, "MIGRATIONS", (*store.MIGRATIONS,
                                              "ALTER TABLE recordings ADD COLUMN extra TEXT"))
    monkeypatch.setattr(store, "SCHEMA_VERSION", len(store.MIGRATIONS))
    with Catalogue.open(path) as catalogue:
        assert catalogue.count() == 1
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA user_version").fetchone()[0] == store.SCHEMA_VERSION
    assert "extra" in [c[1] for c in db.execute("PRAGMA table_info(recordings)")]


def test_a_newer_catalogue_is_refused_and_left_alone(tmp_path):
    path = tmp_path / "C.sqlite"
    Catalogue.open(path).close()
    db = sqlite3.connect(path)
    db.execute(f"PRAGMA user_version = {store.SCHEMA_VERSION + 1}")
    db.close()
    before = path.read_bytes()
    with pytest.raises(NewerCatalogueError, match="newer than this cdpr-bench knows"):
        Catalogue.open(path)
    assert path.read_bytes() == before


def test_random_bytes_are_a_damaged_catalogue(tmp_path):
    path = tmp_path / "C.sqlite"
    path.write_bytes(bytes(range(256)) * 64)
    with pytest.raises(DamagedCatalogueError, match="history --rebuild"):
        Catalogue.open(path)


def _csv(folder):
    import pandas as pd

    from analysis import Model, Parameters, simulate

    run = simulate(Model.FREE, Parameters(b_f=0.5), duration=20.0)
    path = folder / "bench é.csv"
    pd.DataFrame({"time_s": run.t, "z1_m": run.z1}).to_csv(path, index=False)
    return path


def _import(csv, out, writer):
    from analysis import Model, Parameters
    from app.import_record import import_record
    from daq.channels import load_channel_map

    return import_record(csv, out, Model.FREE, Parameters(b_f=0.5), load_channel_map(),
                         catalogue=writer)


def test_import_indexes_its_recording(tmp_path):
    said = []
    writer = CatalogueWriter(tmp_path / "C.sqlite", said.append)
    _import(_csv(tmp_path), tmp_path / "imported 1.h5", writer)
    with Catalogue.open(tmp_path / "C.sqlite") as catalogue:
        (found,) = catalogue.recordings()
    assert said == [] and found.path == str(tmp_path / "imported 1.h5")
    assert (found.backend, found.model, found.parameters["b_f"]) == ("imported", "free", 0.5)
    assert "k_a" not in found.parameters  # the free model has no damper


def test_a_failing_catalogue_is_said_once_and_the_recordings_are_written(tmp_path,
                                                                          monkeypatch):
    """Read-only or full disk (as root, permissions do not stop a write: the store's error is
    what a full or read-only disk gives it)."""
    def full(*_args, **_kwargs):
        raise CatalogueError("C.sqlite: cannot write to the catalogue: database or disk is full")

    monkeypatch.setattr(Catalogue, "put_recordings", full)
    said = []
    writer = CatalogueWriter(tmp_path / "C.sqlite", said.append)
    csv = _csv(tmp_path)
    for k in range(3):
        _import(csv, tmp_path / f"r{k}.h5", writer)
        assert (tmp_path / f"r{k}.h5").is_file()
    assert len(said) == 1 and writer.failed
    assert "disk is full" in said[0] and f"history --rebuild {tmp_path} --catalog" in said[0]


def test_earlier_runs_are_those_of_the_same_protocol_and_parameters(tmp_path):
    from dataclasses import replace

    from app.catalogue.compare import earlier_rows
    from app.protocol import load_protocol

    protocol = load_protocol(ROOT / "protocols" / "tmd.toml")
    used = {n: protocol.parameters.as_dict()[n] for n in protocol.model.parameter_names}
    same = row(1, 0)
    same = replace(same, protocol="tmd", parameters=used, run_folder="/runs/old")
    rows = [same,
            replace(same, path="/runs/now/rep1.h5", run_folder="/runs/now"),  # this run
            replace(same, path="/runs/x/rep1.h5", parameters={**used, "k_a": 13.0}),
            replace(same, path="/runs/y/rep1.h5", protocol="tmd_heavy")]
    path = tmp_path / "C.sqlite"
    with Catalogue.open(path) as catalogue:
        catalogue.put_recordings(rows)
    assert [r.path for r in earlier_rows(path, protocol, Path("/runs/now"))] == [same.path]


def test_where_the_catalogue_is(tmp_path, monkeypatch):
    monkeypatch.setenv("CDPR_BENCH_CATALOG", str(tmp_path / "env.sqlite"))
    assert catalogue_path(tmp_path / "given.sqlite") == tmp_path / "given.sqlite"
    assert catalogue_path() == tmp_path / "env.sqlite"
    monkeypatch.delenv("CDPR_BENCH_CATALOG")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    assert catalogue_path() == tmp_path / "data" / "cdpr-bench" / "catalogue.sqlite"


def test_every_cut_and_flipped_byte_is_a_catalogue_error_or_a_readable_catalogue(tmp_path,
                                                                                   capsys):
    """The class of damage, not one example: cuts at every page and inside the header, a
    flipped byte every 2039; each open-and-query raises CatalogueError or answers, nothing
    else, and ``history --json`` answers or says one line."""
    from app.cli.main import main

    good = tmp_path / "good.sqlite"
    with Catalogue.open(good) as catalogue:
        catalogue.put_recordings(row(i) for i in range(200))
    db = sqlite3.connect(good)
    db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    db.close()
    raw = good.read_bytes()
    damaged = tmp_path / "damaged.sqlite"
    variants = [raw[:n] for n in (*range(1, 100, 13), *range(100, len(raw), 4096))]
    variants += [raw[:k] + bytes([raw[k] ^ 0xFF]) + raw[k + 1:] for k in range(0, len(raw), 2039)]
    errors = 0
    for data in variants:
        damaged.write_bytes(data)
        for tail in ("-wal", "-shm"):
            damaged.with_name(damaged.name + tail).unlink(missing_ok=True)
        try:
            with Catalogue.open(damaged) as catalogue:
                assert len(catalogue.recordings()) <= 200
        except CatalogueError as err:
            errors += 1
            assert str(damaged) in str(err)
        code = main(["history", "--catalog", str(damaged), "--json"])
        err = capsys.readouterr().err
        assert (code, err) == (0, "") or (code == 1 and err.count("\n") == 1), err
    assert errors > len(variants) // 4
