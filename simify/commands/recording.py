"""``--record FILE.rrd`` and ``--watch PORT`` for the commands that work long (optimize, execute).

The recording is written while the command works (:mod:`simify.view.live`) and completed when
its folder is; ``--watch`` serves it live in rerun's web viewer on 127.0.0.1. Both need the
optional view extra; without it the command refuses to start (exit 2) rather than run
unrecorded.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def add_record_flags(parser) -> None:
    """Add ``--record`` and ``--watch`` to a command's parser."""
    parser.add_argument(
        "--record",
        default=None,
        metavar="FILE.rrd",
        help="write a rerun recording while the command works (FILE.rrd.part until it is"
        " done; open it with rerun, or the folder with simify view); needs the view extra",
    )
    parser.add_argument(
        "--watch",
        type=int,
        default=None,
        metavar="PORT",
        help="with --record, also serve the recording live in the web viewer on"
        " 127.0.0.1:PORT while the command runs (0: a free port)",
    )


def check_record_flags(args) -> str | None:
    """Why the flags cannot be used (a message), or None."""
    if args.watch is not None and args.record is None:
        return "--watch serves the recording: pass --record FILE.rrd too"
    if args.record is None:
        return None
    if not str(args.record).endswith(".rrd"):
        return f"--record {args.record}: the file must end in .rrd"
    missing = rerun_missing()  # before any work: no run starts that could not be recorded
    return None if missing is None else f"--record: {missing}"


def rerun_missing() -> str | None:
    """Why the recordings cannot be written (the view extra is missing), or None."""
    from simify.view.canvas import import_rerun
    from simify.view.errors import ViewerMissing

    try:
        import_rerun()
    except ViewerMissing as exc:
        return str(exc)
    return None


@contextlib.contextmanager
def live_recording(args, kind: str) -> Iterator[Any]:
    """The command's :class:`~simify.view.live.LiveRecording`, or None without ``--record``.

    On an exception inside, what was logged stays in ``FILE.rrd.part``.

    Raises:
        SystemExit: The viewer is missing or the port is taken (exit code 2).
    """
    if args.record is None:
        yield None
        return
    from simify.view.errors import ViewerMissing, ViewError

    try:
        from simify.view.live import LiveRecording

        live = LiveRecording(args.record, kind, watch_port=args.watch)
    except (ViewerMissing, ViewError, RuntimeError) as exc:
        print(f"simify: --record: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if live.url is not None:
        print(f"watch it live: {live.url}", flush=True)
    try:
        yield live
    except BaseException:
        live.abandon()
        print(f"simify: the recording so far: {live.file}.part", file=sys.stderr)
        raise


def finish_recording(live: Any, folder: str | Path, scene_dir: str | Path | None = None) -> None:
    """Complete a live recording from the command's finished folder (a note if it cannot)."""
    if live is None:
        return
    from simify.view.errors import ViewError

    try:
        live.finish(folder, scene_dir=scene_dir)
    except ViewError as exc:  # the folder is written; only its summary is missing
        live.close()
        print(f"simify: --record: the folder's summary is not recorded: {exc}", file=sys.stderr)
        return
    print(f"wrote {live.file}")
