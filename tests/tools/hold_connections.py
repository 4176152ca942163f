#!/usr/bin/env python3
"""Opens N connections to a unix socket and holds them, sending nothing, until stdin closes.

Usage: hold_connections.py SOCKET N
Prints the first line the daemon sent on the last connection (a refusal, if it refused it),
then "held N". Used by tests/e2e_safety.rs (a process has a limited number of files, so
the test spreads its 20,000 connections over several of these).
"""
import socket
import sys

path, n = sys.argv[1], int(sys.argv[2])
held = []
for i in range(n):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(path)
    held.append(s)
last = held[-1]
last.settimeout(5)
try:
    line = last.makefile("r").readline().strip()
except OSError as e:
    line = f"no line: {e}"
print(line, flush=True)
print(f"held {len(held)}", flush=True)
sys.stdin.read()
