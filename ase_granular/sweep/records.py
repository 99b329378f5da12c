"""A store's records: one line of strict JSON each, what counts as one when read back,
which one of a task's records is kept (the stores' shared rules), and which record is a
task's (:func:`_of_tasks`)."""
import json

from .spec import normalised_task_id


def _parse_record(line):
    """The record in one line (bytes, or str), or None if it is not a record."""
    try:
        value = json.loads(line.decode("utf-8") if isinstance(line, bytes) else line)
    except (UnicodeDecodeError, ValueError, RecursionError, TypeError):
        return None
    return value if _is_record(value) else None


def _is_record(value):
    return (isinstance(value, dict) and isinstance(value.get("id"), str) and value["id"] != ""
            and isinstance(value.get("status"), str))


def _encode_record(record):
    """One line of strict JSON (no NaN or Infinity tokens), newline-terminated."""
    if not _is_record(record):
        raise ValueError(f"not a record (a dict with a string id and status): {record!r:.200}")
    return (json.dumps(record, allow_nan=False) + "\n").encode("ascii")


def _merge_record(records, record, key=None):
    """Merge ``record`` into ``records`` (a dict id -> record, in order of first appearance)
    under ``key`` (default: its id); True if it is now the one kept for it.

    One record per task id: an "ok" record is kept over a later record that is
    not ok, and otherwise the last one written wins.  Why: a sweep re-runs a
    task only when its record is not ok (``retry_failed``, or a timeout), so a
    later ok record supersedes an earlier failure, and a later record of the
    same kind is a deliberate re-run; a failure written after a result can only
    come from a duplicated line or a race, and must not hide the computed result.
    """
    key = record["id"] if key is None else key
    old = records.get(key)
    if old is None or record["status"] == "ok" or old["status"] != "ok":
        records[key] = record
        return True
    return False


def _of_tasks(records, ids):
    """The records of the tasks ``ids``: a dict task id -> record, from a store's ``records``
    (a dict id -> record).

    A task's record is the one under its id, or one under another id whose
    parameters are the task's (:func:`.spec.normalised_task_id`): a store
    written before the real parameters were held as floats named a task
    after the spelling of its parameters (``alpha = 2``, ``alpha = 2.0``), and
    such a record is the task's, kept with its own id.  Of several, the one
    :func:`_merge_record` keeps (an ok one over one that is not).
    """
    ids = set(ids)
    out = {}
    for record in records.values():
        key = record["id"] if record["id"] in ids else normalised_task_id(record.get("params"))
        if key in ids:
            _merge_record(out, record, key)
    return out


def _packing_of(records, task_id):
    """The record of ``task_id`` if it is ok; else a KeyError or ValueError saying why
    there is no packing."""
    record = records.get(task_id)
    if record is None:
        raise KeyError(f"no record of task {task_id!r} in this store")
    if record["status"] != "ok":
        raise ValueError(f"task {task_id!r} has no packing: its record is {record['status']!r} "
                         f"({record.get('error', '')})")
    return record
