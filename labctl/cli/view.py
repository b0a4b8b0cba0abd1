"""``labctl view``: the live view's page over a recorded session, with a time slider.

    labctl view SESSION.h5 [--port P] [--host H]

The session may be complete or still being written (it is followed as it grows). The page is
the one ``--live`` serves for a running experiment; its controls are refused here.
"""

from __future__ import annotations

import argparse
import time

ORDER = 45


def register(subparsers) -> None:
    p = subparsers.add_parser("view", help="the live view's page over a recorded session",
                              description=__doc__.split("\n\n", 1)[0])
    p.add_argument("session", metavar="SESSION.h5")
    p.add_argument("--port", type=int, default=8765, help="port to serve on (default 8765; 0: any free one)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1; any other needs the printed token)")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from labctl.cli._experiment import live_thresholds
    from labctl.live.server import LiveServer, check_port
    from labctl.live.session_source import SessionSource

    where = f"--port {args.port}" if args.host == "127.0.0.1" else f"--host {args.host} --port {args.port}"
    check_port(args.port, where)  # before the session is opened or any thread started
    source = SessionSource(args.session)
    try:
        source.info.thresholds = live_thresholds(source.protocol)
        server = LiveServer(source, args.host, args.port, where=where).start()
    except BaseException:
        source.close()
        raise
    print(f"viewing {args.session} ({source.reader.state}, {source.n_ticks()} ticks) at {server.url}", flush=True)
    print("Ctrl-C to stop", flush=True)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        return 0
    finally:
        server.stop()
        source.close()
