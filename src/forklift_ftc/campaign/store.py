"""Resumable campaign storage: Parquet chunk files plus a JSON manifest.

Directory layout::

    DIR/manifest.json                      what is complete (the only source of truth)
    DIR/campaign.toml                      the spec as given (when run from a file)
    DIR/campaign.json                      the normalised spec (for reading and hashing)
    DIR/chunks/runs-0000000-0000050.parquet   rows of runs [0, 50), one row per (run, controller)
    DIR/.lock                              flock held by the running process

Crash safety (the process may be killed at any instant, SIGKILL included):

* a chunk is written to a hidden temporary name in ``chunks/``, flushed and fsync'ed, then
  atomically renamed to its final name, and the directory is fsync'ed;
* only then is the manifest updated, again by write-temp / fsync / rename / fsync-directory;
* a reader trusts only chunks listed in the manifest, and checks each file's size and SHA-256
  against it.  A chunk file that is not listed (killed between the rename and the manifest
  update) and any temporary file are deleted on resume and the runs are computed again;
* the listed run ranges are disjoint by construction (pending ranges are the complement of the
  listed ones), so a resumed campaign has no lost and no duplicated run.

Results do not depend on the chunking: chunks are pure functions of (spec, run range).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import math
import os
from pathlib import Path

from ..errors import ParameterError

FORMAT = "forklift-ftc-campaign/1"
MANIFEST = "manifest.json"
CHUNK_DIR = "chunks"


def result_schema(monitored, n_thresholds: int):
    """The pyarrow schema of the result rows (per-sensor columns for each monitored sensor)."""
    import pyarrow as pa

    f64, b, s, i64 = pa.float64(), pa.bool_(), pa.string(), pa.int64()
    cols = [("run_id", i64), ("variant", s), ("diagnoser", s), ("status", s), ("reason", s), ("fault_free", b),
            ("fault_type", s), ("fault_sensor", s), ("magnitude", f64), ("fault_param", f64), ("onset", f64),
            ("duration", f64), ("fault_end", f64), ("speed", f64), ("load_kg", f64), ("dA_norm", f64),
            ("dB_norm", f64), ("theta_on", b), ("theta_amp", f64), ("noise_sd", f64), ("ref_value", f64),
            ("J", f64), ("fault_active", b), ("detected", b), ("t_detect", f64), ("detection_delay", f64),
            ("det_delay_rethr", f64),
            ("isolated", b), ("false_alarm", b), ("n_false_flags", i64), ("missed", b), ("first_flag", s)]
    cols += [(f"flag_t_{m}", f64) for m in monitored]
    cols += [("recon_rmse", f64), ("recon_nrmse", f64), ("fault_rms", f64), ("fault_peak", f64), ("t_rec", f64),
             ("t_rec10", f64), ("peak_dev_rel", f64)]
    cols += [(f"peak_dev_{m}", f64) for m in monitored]
    cols += [("peak_u", f64), ("max_false_fhat", f64)]
    cols += [(f"hl_{m}", f64) for m in monitored]
    cols += [("fa_level", f64), ("det_level", f64), ("det_delay_grid", pa.list_(f64, n_thresholds))]
    cols += [("detectable", b), ("size_ratio", f64)]
    return pa.schema(cols)


def rows_to_table(rows: list, monitored, n_thresholds: int):
    """A pyarrow Table of result rows (dicts) with :func:`result_schema`."""
    import pyarrow as pa

    schema = result_schema(monitored, n_thresholds)
    missing = [f.name for f in schema if rows and f.name not in rows[0]]
    if missing:
        raise ParameterError(f"result rows lack column(s) {missing}")  # pragma: no cover - internal
    return pa.Table.from_pylist(rows, schema=schema)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


class CampaignStore:
    """A campaign directory: manifest, spec and chunk files (see the module docstring).

    Use :meth:`open` to create or resume one for writing and :meth:`read` to read one.
    """

    def __init__(self, root, manifest: dict):
        self.root = Path(root)
        self.manifest = manifest

    # -- opening ---------------------------------------------------------------------------
    @classmethod
    def open(cls, root, spec, *, resume: bool = False, spec_text: str | None = None) -> CampaignStore:
        """Create ``root`` for ``spec`` or, with ``resume``, reopen the campaign it holds.

        Raises
        ------
        ParameterError
            ``root`` holds a campaign and ``resume`` is false; or it holds a campaign of another
            spec (results would mix).
        """
        root = Path(root)
        mpath = root / MANIFEST
        if mpath.exists():
            if not resume:
                raise ParameterError(f"{root} already holds a campaign ({MANIFEST}); pass --resume to complete "
                                     "it or choose another --out")
            store = cls.read(root)
            m = store.manifest
            if m.get("spec_hash") != spec.spec_hash:
                old = m.get("spec", {})
                new = spec.results_dict()
                diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
                raise ParameterError(f"{root} holds a campaign of another spec (differs in {', '.join(diff) or '?'}); "
                                     "resume it with the same spec or choose another --out")
            store._clean_debris()
            return store
        root.mkdir(parents=True, exist_ok=True)
        (root / CHUNK_DIR).mkdir(exist_ok=True)
        if spec_text is not None:
            _atomic_write_bytes(root / "campaign.toml", spec_text.encode("utf-8"))
        _atomic_write_bytes(root / "campaign.json", json.dumps(spec.to_dict(), indent=2).encode("utf-8"))
        manifest = {"format": FORMAT, "name": spec.name, "spec_hash": spec.spec_hash, "spec": spec.results_dict(),
                    "n_runs": spec.runs, "variants": list(spec.controllers),
                    "diagnosers": list(spec.detection.diagnoser_list), "monitored": list(spec.monitored),
                    "roc_thresholds": [float(x) for x in spec.detection.roc_thresholds], "created": _now(),
                    "complete": False, "chunks": []}
        if spec_text is not None and spec.source not in ("campaign", ""):
            # the folder a resume from the stored campaign.toml reads its relative paths from
            manifest["spec_dir"] = str(Path(spec.source).resolve().parent)
        store = cls(root, manifest)
        store._clean_debris()
        store._write_manifest()
        return store

    @classmethod
    def read(cls, root) -> CampaignStore:
        """Open an existing campaign directory read-only (its manifest)."""
        root = Path(root)
        mpath = root / MANIFEST
        try:
            manifest = json.loads(mpath.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ParameterError(f"{root} holds no campaign (no {MANIFEST})") from None
        except (OSError, ValueError) as exc:          # ValueError: not UTF-8 or not JSON
            raise ParameterError(f"{mpath}: unreadable manifest: {exc}") from None
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            given = manifest.get("format") if isinstance(manifest, dict) else f"a JSON {type(manifest).__name__}"
            raise ParameterError(f"{mpath}: not a forklift-ftc campaign manifest (expected format {FORMAT!r}, "
                                 f"got {given!r})")
        return cls(root, manifest)

    # -- state -----------------------------------------------------------------------------
    @property
    def n_runs(self) -> int:
        return int(self.manifest["n_runs"])

    def completed_ranges(self) -> list[tuple[int, int]]:
        """Run ranges ``[start, stop)`` of the chunks in the manifest, sorted."""
        return sorted((int(c["start"]), int(c["stop"])) for c in self.manifest["chunks"])

    def runs_done(self) -> int:
        return sum(b - a for a, b in self.completed_ranges())

    @property
    def complete(self) -> bool:
        return self.runs_done() == self.n_runs

    def pending_ranges(self, chunk_size: int) -> list[tuple[int, int]]:
        """The complement of the completed ranges in ``[0, n_runs)``, cut into chunks of at most
        ``chunk_size`` runs."""
        out, pos = [], 0
        gaps = []
        for a, b in self.completed_ranges() + [(self.n_runs, self.n_runs)]:
            if a > pos:
                gaps.append((pos, a))
            pos = max(pos, b)
        for a, b in gaps:
            for s in range(a, b, chunk_size):
                out.append((s, min(b, s + chunk_size)))
        return out

    # -- writing ---------------------------------------------------------------------------
    @contextlib.contextmanager
    def locked(self):
        """Hold an exclusive lock on the directory (released by the OS if the process dies)."""
        import fcntl

        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise ParameterError(f"{self.root} is in use by another campaign process") from None
            yield self
        finally:
            os.close(fd)

    def _clean_debris(self) -> None:
        """Delete temporary files and chunk files the manifest does not list (incomplete work)."""
        listed = {c["file"] for c in self.manifest["chunks"]}
        cdir = self.root / CHUNK_DIR
        cdir.mkdir(exist_ok=True)
        for p in cdir.iterdir():
            rel = f"{CHUNK_DIR}/{p.name}"
            if p.name.endswith(".tmp") or (p.suffix == ".parquet" and rel not in listed):
                p.unlink()
        for p in self.root.glob(".*.tmp"):
            p.unlink()
        # a listed chunk that is missing or altered is dropped and recomputed
        keep = []
        for c in self.manifest["chunks"]:
            path = self.root / c["file"]
            if path.exists() and path.stat().st_size == c["bytes"] and _sha256(path) == c["sha256"]:
                keep.append(c)
        if len(keep) != len(self.manifest["chunks"]):
            self.manifest["chunks"] = keep
            self.manifest["complete"] = False
            self._write_manifest()

    def _write_manifest(self) -> None:
        self.manifest["updated"] = _now()
        _atomic_write_bytes(self.root / MANIFEST, json.dumps(self.manifest, indent=1).encode("utf-8"))

    def write_chunk(self, start: int, stop: int, table, *, elapsed_s: float = math.nan) -> Path:
        """Write the rows of runs ``[start, stop)`` atomically and record them in the manifest."""
        import pyarrow.parquet as pq

        done = self.completed_ranges()
        if any(a < stop and start < b for a, b in done):
            raise ParameterError(f"runs [{start}, {stop}) overlap a completed chunk")  # pragma: no cover
        ids = table.column("run_id").to_pylist()
        if ids and (min(ids) < start or max(ids) >= stop or len(set(ids)) != stop - start):
            raise ParameterError(f"chunk [{start}, {stop}) holds run ids outside it or misses some")
        name = f"runs-{start:07d}-{stop:07d}.parquet"
        final = self.root / CHUNK_DIR / name
        tmp = final.with_name(f".{name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            pq.write_table(table, f, compression="zstd")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
        _fsync_dir(final.parent)
        self.manifest["chunks"].append({"start": int(start), "stop": int(stop), "file": f"{CHUNK_DIR}/{name}",
                                        "rows": int(table.num_rows), "bytes": final.stat().st_size,
                                        "sha256": _sha256(final), "elapsed_s": float(elapsed_s),
                                        "written": _now()})
        self.manifest["complete"] = self.complete
        self._write_manifest()
        return final

    def finish_if_complete(self) -> bool:
        if self.complete and not self.manifest.get("complete_at"):
            self.manifest["complete"] = True
            self.manifest["complete_at"] = _now()
            self._write_manifest()
        return self.complete

    # -- reading ---------------------------------------------------------------------------
    def read_table(self, *, verify: bool = True):
        """All rows of the chunks listed in the manifest, sorted by run then controller.

        Raises ParameterError if a listed chunk is missing or its size / checksum differs, or if
        two chunks overlap.
        """
        import pyarrow as pa
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

        tables = []
        last = 0
        chunks = sorted(self.manifest["chunks"], key=lambda c: c["start"])
        for c in chunks:
            if c["start"] < last:
                raise ParameterError(f"{self.root}: chunks overlap at run {c['start']}")
            last = c["stop"]
            path = self.root / c["file"]
            if verify and (not path.exists() or path.stat().st_size != c["bytes"] or _sha256(path) != c["sha256"]):
                raise ParameterError(f"{path}: missing or altered since it was written (resume recomputes it)")
            tables.append(pq.read_table(path))
        if not tables:
            return None
        t = pa.concat_tables(tables)
        order = {v: k for k, v in enumerate(self.manifest["variants"])}
        rank = pa.array([order[v] for v in t.column("variant").to_pylist()], pa.int64())
        t = t.append_column("_rank", rank).sort_by([("run_id", "ascending"), ("_rank", "ascending")])
        t = t.drop_columns(["_rank"])
        if pc.count_distinct(t.column("run_id")).as_py() != self.runs_done():
            raise ParameterError(f"{self.root}: the chunks hold other runs than the manifest lists")
        return t


def load_results(root, *, allow_partial: bool = True):
    """The results of the campaign in ``root`` as a pandas DataFrame (one row per run and
    controller; ``det_delay_grid`` holds numpy arrays).

    Parameters
    ----------
    root : path
    allow_partial : bool
        Accept an incomplete campaign (default); otherwise raise ParameterError.
    """
    store = CampaignStore.read(root)
    if not allow_partial and not store.complete:
        raise ParameterError(f"{root}: campaign incomplete ({store.runs_done()}/{store.n_runs} runs); "
                             "complete it with --resume")
    t = store.read_table()
    if t is None:
        import pandas as pd

        return pd.DataFrame()
    return t.to_pandas()
