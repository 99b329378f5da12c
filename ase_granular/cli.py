"""Command line: ``ase-granular sweep sweep.toml [--store FOLDER | --store NAME.db]
[--workers N | --scheduler ADDRESS | --serial] [--timeout SECONDS]``."""
import argparse
import sys
from pathlib import Path


def main(argv=None):
    parser = argparse.ArgumentParser(prog="ase-granular")
    commands = parser.add_subparsers(dest="command", required=True)
    sweep = commands.add_parser("sweep", help="run (or resume) a sweep of packings on Dask")
    sweep.add_argument("file", help="sweep description (.toml or .json)")
    sweep.add_argument("--store", help="where the results go: a folder (JSON lines and extxyz "
                                       "packings; default: next to the file, named after it) "
                                       "or an ASE database (a name ending in .db, or a "
                                       "postgresql:// or mysql:// URL), one row per task")
    sweep.add_argument("--backend", choices=("jsonl", "db"),
                       help="the kind of store whatever its name (default: by the name)")
    sweep.add_argument("--claims", metavar="FOLDER",
                       help="for a database: the folder of the runs' claims (default: "
                            "NAME.db.claims; a database server needs one all runs share)")
    where = sweep.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    where.add_argument("--scheduler", help="address of a running Dask scheduler")
    where.add_argument("--serial", action="store_true", help="run in this process, no Dask")
    sweep.add_argument("--retry-failed", action="store_true",
                       help="run again the tasks recorded as errors or timeouts")
    sweep.add_argument("--timeout", type=_seconds, metavar="SECONDS",
                       help="stop a task that runs longer and record it as a timeout "
                            "(default: no limit)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    from .ensemble import Sweep, open_store, run_sweep
    description = Sweep.from_file(args.file)
    try:
        store = open_store(args.store or Path(args.file).with_suffix(""), args.backend,
                           claims=args.claims)
    except ValueError as error:
        parser.error(str(error))
    client = None
    if args.serial:
        client = "serial"
    elif args.scheduler:
        from dask.distributed import Client
        client = Client(args.scheduler)
    records = run_sweep(description, store, client=client, workers=args.workers,
                        retry_failed=args.retry_failed, progress=not args.quiet,
                        timeout=args.timeout)
    failed = [r for r in records if r["status"] != "ok"]
    print(f"{len(records)} tasks recorded in {store.path}, {len(failed)} failed")
    left = len(description.tasks()) - len(records)
    if left:
        print(f"{left} tasks not recorded yet: claimed by another run on this store")
    for r in failed:
        print(f"  {r['id']}: {r['status']}: {r.get('error', '')}")
    return 1 if failed else 0


def _seconds(text):
    value = float(text)
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


if __name__ == "__main__":
    sys.exit(main())
