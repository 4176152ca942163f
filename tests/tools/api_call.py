#!/usr/bin/env python3
"""Sends request lines to the shaker daemon's unix socket and prints each reply line.

Usage: api_call.py SOCKET REQUEST_JSON [REQUEST_JSON ...]

The end-to-end tests run it as another uid (the daemon checks its peer's credentials), so it is
a plain client with nothing of the daemon's code. A connection the daemon refuses prints the
refusal line it sent, and then nothing more.
"""
import json
import socket
import sys


def main():
    path, requests = sys.argv[1], sys.argv[2:]
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(10)
    s.connect(path)
    f = s.makefile("rwb")
    for r in requests:
        try:
            f.write(r.encode() + b"\n")
            f.flush()
        except (BrokenPipeError, ConnectionResetError):
            pass
        try:
            line = f.readline()
        except ConnectionResetError:
            break
        if not line:
            break
        print(json.dumps(json.loads(line)), flush=True)


if __name__ == "__main__":
    main()
