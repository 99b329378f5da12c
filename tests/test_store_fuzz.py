"""A property-based fuzzer of the sweep's results stores (issue 13, item 4; issue 15, item 5).

Random sequences of appends (one at a time and from concurrent threads), torn
writes (a writer killed mid-write: a record's line cut short in a folder's
file, a transaction never committed in a database), junk (JSON that is not a
record, bytes that are not UTF-8, rows that are not records), records
written twice and the end of the store lost (a file cut at a random byte, the
last rows of a database deleted), interleaved with reads; on both stores,
through the adapters of test_db_store.py.

Invariant: every record whose append completed (and that no cut took away)
is read back exactly once, with the one-per-id rule of the store (an ok
record is kept over a later one that is not, otherwise the last wins), and
reading never raises.  Checked after every step, both by a fresh full read
(:func:`read_results`) and by one long-lived, incremental reader.

Syncing to disk is stubbed out here (``os.fsync``, SQLite's
``synchronous``: 4 to 20 ms an append, and durability across a power cut is
not what a fuzzer can check); test_ensemble.py and test_db_store.py run the
stores with it.
"""
import json
import os
import tempfile
import threading

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_db_store import STORES

from ase_granular.sweep import open_store, read_results

IDS = ["a", "b", "0123456789abcdef"]
STATUSES = ["ok", "ok", "error", "timeout"]


def is_record(value):
    return (isinstance(value, dict) and isinstance(value.get("id"), str) and value["id"] != ""
            and isinstance(value.get("status"), str))


def is_record_line(line):
    try:
        return is_record(json.loads(line.decode("utf-8")))
    except (UnicodeDecodeError, ValueError, RecursionError):
        return False


def never_a_record(junk):
    """No line of ``junk``, nor any prefix of one (a truncation may cut it), is a record.

    (A record is a JSON object, so only a prefix ending in a closing brace can be one.)"""
    return not any(is_record_line(line[:end + 1]) for line in junk.split(b"\n")
                   for end in range(len(line)) if line[end:end + 1] == b"}")


def expected(entries):
    """What a read must return: ``entries`` are (position, record), the position where the
    store holds it (a file's offset of its end, a database's row id)."""
    out = {}
    for _, record in sorted(entries, key=lambda entry: entry[0]):
        old = out.get(record["id"])
        if old is None or record["status"] == "ok" or old["status"] != "ok":
            out[record["id"]] = record
    return list(out.values())


payloads = st.one_of(st.integers(), st.floats(allow_nan=False, allow_infinity=False),
                     st.text(max_size=20), st.lists(st.integers(), max_size=3))
records = st.builds(lambda i, s, p: {"id": i, "status": s, "params": {"k": p}},
                    st.sampled_from(IDS), st.sampled_from(STATUSES), payloads)
json_junk = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                         lambda inner: st.lists(inner, max_size=3)
                         | st.dictionaries(st.sampled_from(["id", "status", "x"]), inner, max_size=3),
                         max_leaves=6)
junk = st.one_of(json_junk.map(lambda v: json.dumps(v).encode()),
                 st.binary(max_size=40),
                 st.sampled_from([b"42", b"null", b"{}", b"[]", b'"x"', b"\xff\xfe\x80",
                                  b'{"id": 3, "status": "ok"}', b'{"status": "ok"}',
                                  b'{"id": "a"}', b"[" * 5000, b"NaN"])
                 ).filter(never_a_record)
STEPS = {
    "append": st.tuples(st.just("append"), records),
    "concurrent": st.tuples(st.just("concurrent"), st.lists(records, min_size=2, max_size=4)),
    "torn": st.tuples(st.just("torn"), records, st.floats(0, 1)),
    "junk": st.tuples(st.just("junk"), junk),
    "duplicate": st.tuples(st.just("duplicate"), st.integers(0, 1000)),
    "truncate": st.tuples(st.just("truncate"), st.floats(0, 1)),
    "read": st.tuples(st.just("read")),
}
# appends are most of a real store's life; the rest is what goes wrong around them
steps = st.sampled_from(["append"] * 6 + ["read"] * 2 + sorted(set(STEPS) - {"append", "read"})
                        ).flatmap(STEPS.__getitem__)


@pytest.fixture(scope="module")
def no_sync():
    from ase.db.sqlite import SQLite3Database
    connect = SQLite3Database._connect

    def unsynced(self):
        con = connect(self)
        con.execute("PRAGMA synchronous=OFF")
        return con

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(os, "fsync", lambda fd: None)
        patch.setattr(SQLite3Database, "_connect", unsynced)
        yield


FUZZ = dict(deadline=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@settings(max_examples=300, **FUZZ)
@given(ops=st.lists(steps, min_size=8, max_size=40))
def test_no_record_lost_or_doubled_and_reading_never_raises_in_a_folder(no_sync, ops):
    run(STORES["jsonl"], ops)


@settings(max_examples=80, **FUZZ)     # a database's step costs about ten times a file's
@given(ops=st.lists(steps, min_size=8, max_size=40))
def test_no_record_lost_or_doubled_and_reading_never_raises_in_a_database(no_sync, ops):
    run(STORES["db"], ops)


def run(faults, ops):
    """Do ``ops`` to a fresh store of ``faults``' kind, checking the invariant after each read."""
    with tempfile.TemporaryDirectory() as folder:
        store = faults.store(folder)
        writer, reader = open_store(store), open_store(store)
        entries = []                                     # (position, record) of complete writes
        fresh = iter(range(10**6))

        def check():
            want = expected(entries)
            assert read_results(store) == want
            assert list(reader.records().values()) == want

        for op in ops:
            kind = op[0]
            if kind == "append":
                writer.append(op[1])
                entries.append((faults.last_position(store), op[1]))
            elif kind == "concurrent":                   # distinct ids: any order is right
                batch = [dict(r, id=f"t{next(fresh)}") for r in op[1]]
                barrier = threading.Barrier(len(batch))

                def write(record):
                    barrier.wait()
                    open_store(store).append(record)

                threads = [threading.Thread(target=write, args=(r,)) for r in batch]
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
                entries += [(faults.position(store, r), r) for r in batch]
            elif kind == "torn":
                faults.tear(store, op[1], op[2])
            elif kind == "junk":
                faults.junk(store, op[1])
            elif kind == "duplicate" and entries:
                _, record = entries[op[1] % len(entries)]
                faults.duplicate(store, record)
                entries.append((faults.last_position(store), record))
            elif kind == "truncate":
                cut = faults.truncate(store, op[1])
                if cut is not None:
                    entries = [(end, r) for end, r in entries if end <= cut]
                    check()                              # the long-lived reader sees the cut
            elif kind == "read":
                check()
        check()
