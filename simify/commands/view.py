"""``simify view DIR``: an output folder in a 3D viewer in the browser (simify.view)."""

from __future__ import annotations

import sys
import time

DEFAULT_PORT = 9090


def add_parser(sub) -> None:
    """Register ``view`` on the ``simify`` sub-parsers."""
    cmd = sub.add_parser(
        "view",
        help="show an output folder (real2sim, optimize, execute, run) in a 3D viewer",
        description=(
            "Show an output folder of simify in rerun's web viewer, served on 127.0.0.1: a"
            " scene folder (captured points over the meshes), a search folder (the best"
            " arrangement, the rewards per generation), an execution folder (the arm and the"
            " objects over time) or a simify run folder (all of them). Needs the view extra:"
            ' pip install "simify[view]".'
        ),
    )
    cmd.add_argument("folder", help="the output folder")
    cmd.add_argument(
        "--scene",
        default=None,
        metavar="DIR",
        help="the scene of a lone search or execution folder whose scene is elsewhere (the"
        " viewer reads nothing outside the folders it is given)",
    )
    cmd.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"the page's port (default {DEFAULT_PORT}; 0: a free one)",
    )
    cmd.add_argument("--no-browser", action="store_true", help="print the URL, open nothing")
    cmd.add_argument("--save", default=None, metavar="FILE.rrd", help="also write the recording")
    cmd.add_argument(
        "--no-serve", action="store_true", help="write --save and exit, serving nothing"
    )
    cmd.set_defaults(func=cmd_view)


def cmd_view(args) -> int:
    """Record the folder and serve it until Ctrl-C; a folder that cannot be shown exits 2."""
    from simify.view.errors import ViewerMissing, ViewError
    from simify.view.folders import folder_kind

    start = time.perf_counter()
    if args.no_serve and args.save is None:
        print("simify view: error: --no-serve writes the recording: pass --save FILE.rrd",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        kind = folder_kind(args.folder)  # before anything is imported or served
        from simify.view import server
        from simify.view.record import record_folder
        from simify.view.recorder import Recorder

        port = None if args.no_serve else server.check_port(args.port)

        recorder = Recorder(
            f"simify {kind}", file=args.save, relay_port=None if args.no_serve else 0
        )
        try:
            record_folder(args.folder, recorder, scene_dir=args.scene)
        except BaseException:
            recorder.discard()
            raise
        if args.save is not None:
            print(f"wrote {args.save}")
        if args.no_serve:
            return 0
        url = server.serve(recorder, port, open_browser=not args.no_browser)
    except (ViewError, ViewerMissing) as exc:
        print(f"simify view: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # rerun's: a relay port taken, a sink that cannot open
        print(f"simify view: error: {exc}", file=sys.stderr)
        return 2
    print(f"{kind} folder {args.folder} ready in {time.perf_counter() - start:.1f} s: {url}")
    print("serving on 127.0.0.1; press Ctrl-C to stop", flush=True)
    server.wait()
    return 0
