"""``python -m duav.view --connect tcp/ROBOT:7447``: the Foxglove live view, run on a laptop.

The same node as graph.yaml's ``foxglove`` (``nodes/foxglove_view.py``), in a Zenoh **client**
session to the robot's endpoint, serving ws://127.0.0.1:8765 on the laptop.  Camera frames
are not subscribed unless ``--image`` is given: a raw frame is 2.7 MB, 30 times a second,
which a Wi-Fi link does not carry (the robot-side node sends JPEG thumbnails instead).
"""

from __future__ import annotations

import argparse
import sys
import threading

import yaml
from pydantic import ValidationError

from duav.monitor.app import open_client
from duav.runtime.node import NodeRuntimeSpec
from duav.runtime.zsession import ZenohStartError
from duav.security.policy import SecurityError
from duav.view.sink import ViewServerError
from nodes.foxglove_view import DEFAULT_INPUTS, FoxgloveView


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m duav.view",
        description="Serve a running duav graph to Foxglove (WebSocket protocol, read-only).",
        epilog="then open Foxglove: Open connection -> Foxglove WebSocket -> "
               "ws://127.0.0.1:8765, and import docs/foxglove-layout.json")
    ap.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                    help="the robot's Zenoh endpoint, e.g. tcp/robot-pc:7447 (repeatable)")
    ap.add_argument("--prefix", default="duav", help="graph key prefix (default duav)")
    ap.add_argument("--host", default="127.0.0.1", help="WebSocket listen address")
    ap.add_argument("--port", type=int, default=8765, help="WebSocket port (0: any free one)")
    ap.add_argument("--image", action="store_true",
                    help="also subscribe the camera frames (a fast link only)")
    ap.add_argument("--set", action="append", default=[], metavar="PARAM=VALUE",
                    help="a view parameter (VALUE is YAML), e.g. image_hz=5 (repeatable)")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="stop after S seconds")
    sec = ap.add_argument_group("security (as duav.monitor: the read-only monitor role suffices)")
    sec.add_argument("--user", default=None, help="user (default: the directory's 'monitor')")
    sec.add_argument("--password", default=None, help="password (default: $DUAV_PASSWORD)")
    sec.add_argument("--credentials", default=None, metavar="DIR", help="credentials directory")
    sec.add_argument("--ca", default=None, metavar="PEM", help="CA for tls/ endpoints")
    sec.add_argument("--cert", default=None, metavar="PEM", help="client cert (mutual TLS)")
    sec.add_argument("--key", default=None, metavar="PEM", help="client key (mutual TLS)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    params: dict[str, object] = {"host": args.host, "port": args.port}
    for item in args.set:
        name, sep, raw = item.partition("=")
        if not sep or not name:
            print(f"error: --set {item!r}: expected PARAM=VALUE, e.g. image_hz=5",
                  file=sys.stderr)
            return 2
        params[name] = yaml.safe_load(raw)
    inputs = {k: v for k, v in DEFAULT_INPUTS.items() if args.image or k != "image"}
    spec = NodeRuntimeSpec(id="foxglove_view", prefix=args.prefix, params=params,
                           inputs=inputs, wait_start=False)
    try:
        session = open_client(args, args.connect).session
    except (ZenohStartError, SecurityError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        try:
            node = FoxgloveView(spec, session)
        except ValidationError as exc:
            print(f"error: invalid view parameter: {exc}", file=sys.stderr)
            return 2
        if args.duration is not None:
            timer = threading.Timer(args.duration, node.request_stop, ("duration",))
            timer.daemon = True
            timer.start()
        try:
            return node.run()
        except ViewServerError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    finally:
        session.close()


if __name__ == "__main__":
    raise SystemExit(main())
