#!/usr/bin/env python3
"""Checks that Python polars can read an mpcbo store: the runs table and every artifact of
the latest run (tables, key columns, provenance metadata).

Usage (CI, from the repository root):
    cargo run --release -- run tests/python/toy.yaml --store target/py-store -q
    python3 tests/python/check_store.py target/py-store

Exits non-zero with a message on the first failed check.
"""
import json
import sys
from pathlib import Path

import polars as pl


def fail(msg: str) -> None:
    print(f"check_store: FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def main() -> None:
    store = Path(sys.argv[1] if len(sys.argv) > 1 else "artifacts")
    runs = pl.scan_parquet(str(store / "runs" / "*.parquet")).collect()
    if runs.height == 0:
        fail("no run records")
    for col in ["run_id", "group", "started", "status", "pipeline", "seed", "stages", "metrics"]:
        if col not in runs.columns:
            fail(f"runs table lacks column {col!r} (has {runs.columns})")
    if runs["run_id"].n_unique() != runs.height:
        fail("run ids are not unique")
    latest = runs.sort("started").tail(1)
    if latest["status"][0] != "ok":
        fail(f"latest run {latest['run_id'][0]} has status {latest['status'][0]}")
    stages = latest.select("stages").explode("stages").unnest("stages")
    metrics = latest.select("metrics").explode("metrics").unnest("metrics")
    print(f"runs: {runs.height}; latest {latest['run_id'][0]} with stages {stages['name'].to_list()}")
    n_tables = 0
    for name, key in zip(stages["name"], stages["key"]):
        entry = store / name / key
        manifest = json.loads((entry / "manifest.json").read_text())
        if manifest["key"] != key or manifest["stage"] != name:
            fail(f"{entry}: manifest names {manifest['stage']}/{manifest['key']}")
        for m in metrics.filter(pl.col("stage") == name).iter_rows(named=True):
            if manifest["metrics"].get(m["name"]) != m["value"]:
                fail(f"{name}: metric {m['name']} differs between run record and manifest")
        for table, info in manifest["tables"].items():
            path = entry / info["file"]
            df = pl.read_parquet(path)
            if df.height != info["rows"]:
                fail(f"{path}: {df.height} rows, manifest says {info['rows']}")
            if path.stat().st_size != info["bytes"]:
                fail(f"{path}: size differs from the manifest")
            keys = info["key_columns"]
            missing = [k for k in keys if k not in df.columns]
            if missing:
                fail(f"{path}: key columns {missing} absent")
            if keys and df.select(keys).is_duplicated().any():
                fail(f"{path}: key columns {keys} do not identify rows")
            meta = pl.read_parquet_metadata(path)
            for k, want in [("mpcbo.key", key), ("mpcbo.stage", name), ("mpcbo.table", table),
                            ("mpcbo.kind", manifest["kind"])]:
                if meta.get(k) != want:
                    fail(f"{path}: metadata {k} = {meta.get(k)!r}, want {want!r}")
            if json.loads(meta["mpcbo.key_columns"]) != keys:
                fail(f"{path}: metadata key columns differ from the manifest")
            n_tables += 1
            print(f"  {name}/{table}: {df.height} rows x {df.width} columns, key {keys}: ok")
    if n_tables == 0:
        fail("the latest run has no tables")
    print(f"check_store: ok ({n_tables} tables)")


if __name__ == "__main__":
    main()
