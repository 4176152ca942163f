#!/usr/bin/env python3
"""Size of a shaker recording per hour of scan, and its message bytes per topic.

Usage: recording_size.py FILE.mcap

Hours of scan = control updates x 50 ms (the simulated shaker's 500-sample blocks at 10 kS/s:
one /control message and one /accel block per update).
"""
import collections
import os
import sys

from mcap.reader import make_reader

path = sys.argv[1]
size = os.path.getsize(path)
by = collections.Counter()
n = collections.Counter()
with open(path, "rb") as f:
    for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
        by[channel.topic] += len(message.data)
        n[channel.topic] += 1
hours = n["/control"] * 0.05 / 3600
total = sum(by.values())
print(f"{path}: {size} bytes, {n['/control']} control updates = {hours * 3600:.0f} s of scan, "
      f"{size / hours / 1e6:.1f} MB per hour")
for topic, b in by.most_common():
    print(f"  {topic}: {n[topic]} messages, {b} bytes ({100 * b / total:.1f} % of message bytes)")
