"""The client against a real daemon: every request once, refusals with the daemon's own words,
an event stream that survives a daemon restart."""

import json
import select
import socket
import subprocess

import pytest

from shaker_client import Client, DaemonError, Reconnected, Refused, messages as m

# A scan long enough to be paused, resumed and aborted while it runs (synthetic layer: a trial
# takes well under a second), and a hold to move about in the queue.
LONG_SCAN = """
name = "long"
frequencies_hz = [40, 60, 80, 100, 120]
observable = "ground_truth"
sample_every_s = 0.5
[quench]
accel_g = 2.0
duration_s = 20.0
settle_max_s = 5.0
[approach]
rate_g_per_s = 1.0
settle_s = 0.5
[a_l]
range_g = [0.60, 1.05]
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.5 }
persist_s = 10.0
[a_c]
range_g = [0.60, 1.05]
window_s = 10.0
[search]
method = "psi"
ci95_width_g = 0.002
max_trials = 60
"""

HOLD = "[hold]\nfreq_hz = 80.0\ngamma_g = [0.5, 0.6]\nhold_s = 1.0\nsettle_s = 0.3\n"


class Recording(Client):
    """A client that notes which methods it sent."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.sent = set()
        self.replies = []
        self.lines = []

    def _line(self, method, params):
        line = super()._line(method, params)
        self.lines.append(line)
        return line

    def call(self, method, params=None):
        self.sent.add(method)
        reply = super().call(method, params)
        self.replies.append((method, reply))
        return reply


def validator(ref):
    """A validator of docs/api-schema.json's definition `ref` by the `jsonschema` package (a
    second opinion beside the client's own)."""
    import jsonschema

    from conftest import REPO

    schema = json.loads((REPO / "docs" / "api-schema.json").read_text())
    return jsonschema.Draft202012Validator({"$defs": schema["$defs"], "$ref": ref})


def next_of(events, cls, pred=lambda e: True):
    for ev in events:
        if isinstance(ev, cls) and pred(ev):
            return ev
    raise AssertionError(f"the stream ended before a {cls.__name__}")


def raw_call(addr, line):
    """One request line over a plain socket, as the daemon answers it (no client code)."""
    if isinstance(addr, str) and ":" in addr and not addr.startswith("/"):
        host, port = addr.rsplit(":", 1)
        s = socket.create_connection((host, int(port)), timeout=10)
    else:
        s = socket.socket(socket.AF_UNIX)
        s.settimeout(10)
        s.connect(str(addr))
    with s, s.makefile("rwb") as f:
        f.write(json.dumps(line).encode() + b"\n")
        f.flush()
        return json.loads(f.readline())


def test_every_request_once_each_reply_typed_and_valid(daemon):
    c = Recording(daemon.socket, timeout_s=30)
    status = c.status()
    assert isinstance(status, m.StatusReply) and status.success
    assert status.manager_state is m.ManagerState.IDLE and status.run is None
    assert c.queue_get().items == []
    assert c.history_get().items == []
    assert isinstance(c.audit_get(), m.AuditReply)

    seen = []
    stream = c.subscribe(deadline_s=90)
    events = (seen.append(e) or e for e in stream)
    c.sent.add("subscribe")
    long = c.queue_item_add(LONG_SCAN, protocol_path="long.toml", name="long", seed=3)
    assert isinstance(long, m.QueuedReply) and long.item.name == "long" and long.item.seed == 3
    hold = c.queue_item_add(HOLD, seed=4)
    assert c.queue_item_move(hold.item.uid, 0).pos == 0
    assert [i.uid for i in c.queue_get().items] == [hold.item.uid, long.item.uid]
    assert c.queue_item_remove(hold.item.uid).item.uid == hold.item.uid

    c.queue_start()
    started = next_of(events, m.RunStartedEvent)
    assert started.uid == long.item.uid and started.attempt == 1
    next_of(events, m.TrialFinishedEvent, lambda e: e.uid == long.item.uid)
    assert "pausing" in c.re_pause().msg
    paused = next_of(events, m.PausedEvent)
    assert c.status().manager_state is m.ManagerState.PAUSED
    c.re_resume()
    next_of(events, m.ResumedEvent, lambda e: e.uid == paused.uid)
    # A gain of 1: the injection path is exercised without changing the run.
    assert c.inject_fault({"kind": "accel_gain", "factor": 1.0}).msg.startswith("injected")
    assert c.queue_stop().msg == "queue stopped; the running item finishes first"
    assert c.re_abort("the client's test").msg == "aborting: the client's test"
    ended = next_of(events, m.RunEndedEvent, lambda e: e.uid == long.item.uid)
    assert ended.outcome is m.RunOutcome.ABORTED and ended.reason.endswith("the client's test")
    assert c.estop().msg == "e-stop: drive is off; queue stopped"
    stream.close()

    entry = c.history_get().items[-1]
    assert (entry.uid, entry.outcome) == (long.item.uid, m.RunOutcome.ABORTED)
    audit = c.audit_get().items
    assert [a.what for a in audit][-2:] == ["re_abort", "estop"]
    assert c.sent == set(m.REPLIES), f"not sent: {set(m.REPLIES) - c.sent}"
    # Every request line as sent, every reply and event as the daemon sent it: valid by the
    # jsonschema package too.
    for line in c.lines:
        validator("#/$defs/RequestLine").validate(line)
    for method, reply in c.replies:
        validator(f"#/$defs/{m.REPLIES[method].__name__}").validate(reply)
    kinds = set()
    for ev in seen:
        validator("#/$defs/Event").validate(ev._json)
        kinds.add(ev.event)
    assert {"run_started", "control", "trial_finished", "paused", "resumed", "run_ended"} <= kinds


def test_a_refused_request_raises_with_the_daemons_message(daemon, monkeypatch):
    monkeypatch.delenv("SHAKER_TOKEN", raising=False)
    # No token over TCP.
    said = raw_call(daemon.tcp, {"method": "status"})
    assert said["success"] is False
    with pytest.raises(Refused) as e:
        Client(tcp=daemon.tcp).status()
    assert str(e.value) == e.value.msg == said["msg"]
    assert e.value.msg.startswith("refused: no token")
    with pytest.raises(Refused) as e:
        Client(tcp=daemon.tcp).subscribe()
    assert e.value.msg == said["msg"]

    # The watching role: status yes, queue_start no.
    viewer = Client(tcp=daemon.tcp, token=daemon.token("viewer"))
    assert viewer.status().manager_state is m.ManagerState.IDLE
    said = raw_call(daemon.tcp, {"method": "queue_start", "token": daemon.token("viewer")})
    with pytest.raises(Refused) as e:
        viewer.queue_start()
    assert e.value.msg == said["msg"]
    assert e.value.msg == (
        "refused: `queue_start` needs the operating role; token viewer via tcp has watching"
    )
    assert e.value.method == "queue_start"

    # A wrong token; the operator's token from a file, as `shaker token show > FILE` writes it.
    with pytest.raises(Refused, match="wrong token"):
        Client(tcp=daemon.tcp, token="shk_" + "0" * 64).status()
    token_file = daemon.root / "operator.token"
    token_file.write_text(daemon.token("operator") + "\n")
    op = Client(tcp=daemon.tcp, token_file=token_file)
    assert op.queue_start().msg == "queue started"

    # Not a refusal: a request the daemon cannot do now, in its words.
    with pytest.raises(DaemonError) as e:
        op.re_pause()
    assert not isinstance(e.value, Refused) and e.value.msg == "no run to pause"
    with pytest.raises(DaemonError, match="bad request `queue_item_move`"):
        op.call("queue_item_move", {"uid": "x", "pos": -1})

    # Every refusal above is in the audit trail, as the daemon's message.
    refusals = [a for a in op.audit_get().items if not a.accepted]
    assert any(a.msg.startswith("refused: no token") for a in refusals)
    assert any(a.what == "queue_start" and a.role is m.Role.WATCHING for a in refusals)


@pytest.mark.parametrize("via", ["unix", "tcp"])
def test_an_event_stream_survives_a_daemon_restart(daemon, via):
    if via == "unix":
        c = Client(daemon.socket)
    else:
        c = Client(tcp=daemon.tcp, token=daemon.token("operator"))
    events = c.subscribe(retry_for_s=30, retry_every_s=0.05, deadline_s=60)
    first = c.queue_item_add(HOLD, seed=1)
    before = next_of(events, m.QueueChangedEvent)
    daemon.restart()
    back = next(events)
    assert isinstance(back, Reconnected) and back.attempts >= 1, back
    # The request connection broke too; the client opens a new one.
    second = c.queue_item_add(HOLD, seed=2)
    # The new daemon's event for it comes on the same iterator (its counters start again).
    after = next_of(events, m.QueueChangedEvent)
    queue = c.queue_get()
    assert after.queue_counter == queue.queue_counter
    assert before.queue_counter >= 1
    # The queue came back from the daemon's journal.
    assert [i.uid for i in queue.items] == [first.item.uid, second.item.uid]
    events.close()


def test_a_connection_the_daemon_closed_when_idle_is_reopened(tmp_path):
    from conftest import Daemon

    d = Daemon(tmp_path, socket_extra="idle_timeout_s = 1\n")
    try:
        c = Client(d.socket)
        c.status()
        # The daemon says "closing: no request for 1 s" on the open connection and closes it.
        readable, _, _ = select.select([c._conn.sock], [], [], 10)
        assert readable, "the daemon did not close the idle connection"
        # The next request goes on a new connection instead of reading that line as its reply.
        assert c.status().manager_state is m.ManagerState.IDLE
    finally:
        d.stop()


def test_the_coverage_sweep_example_queues_three_runs_and_reports_them(daemon):
    import sys

    from conftest import REPO

    p = subprocess.run(
        [sys.executable, str(REPO / "examples" / "coverage_sweep.py"), "--socket",
         str(daemon.socket), "--json", "--timeout-s", "100"],
        capture_output=True, text=True, timeout=120,
    )
    assert p.returncode == 0, p.stderr
    rows = json.loads(p.stdout)
    assert [r["coverage"] for r in rows] == [0.25, 0.375, 0.5]
    history = Client(daemon.socket).history_get().items
    assert [e.outcome for e in history] == [m.RunOutcome.COMPLETED] * 3
    for r, e in zip(rows, history):
        assert e.results["records"][0]["value"] == r
        for t in ("a_l", "a_c"):
            lo, hi = r[f"{t}_ci95_g"]
            assert lo <= r[f"{t}_g"] <= hi and r[f"{t}_trials"] > 0


def test_the_cli_json_replies_validate_against_the_schema(daemon):
    """`shaker status|queue|history --json` print the daemon's replies: the schema's types."""
    from conftest import shaker_bin
    from shaker_client import check_reply

    Client(daemon.socket).queue_item_add(HOLD, seed=1)
    for args, method in ((["status"], "status"), (["queue"], "queue_get"),
                         (["history"], "history_get"), (["history", "--audit"], "audit_get")):
        p = subprocess.run([str(shaker_bin()), *args, "--json", "--socket", str(daemon.socket)],
                           capture_output=True, text=True, timeout=30)
        assert p.returncode == 0, p.stderr
        reply = check_reply(method, json.loads(p.stdout))
        assert type(reply) is m.REPLIES[method]
    assert len(check_reply("queue_get", json.loads(subprocess.run(
        [str(shaker_bin()), "queue", "--json", "--socket", str(daemon.socket)],
        capture_output=True, text=True, timeout=30).stdout)).items) == 1


def test_the_docs_python_example_runs_and_exits_cleanly(daemon):
    """docs/api.md's example, as a script: it prints the trials and a_l, and the interpreter's
    exit with its event stream left open is clean (the reader thread holds no lock)."""
    import os
    import re
    import sys

    from conftest import REPO

    doc = (REPO / "docs" / "api.md").read_text()
    code = re.search(r"A scan's trials as they finish.*?```python\n(.*?)```", doc, re.S).group(1)
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       timeout=60, env={**os.environ, "SHAKER_SOCKET": str(daemon.socket)})
    assert p.returncode == 0 and "Fatal" not in p.stderr, p.stderr
    lines = p.stdout.splitlines()
    assert len(lines) == 5 and all(" a_" in x for x in lines[:4]), p.stdout
    a_l = float(lines[-1])
    entry = Client(daemon.socket).history_get().items[-1]
    assert a_l == entry.results["results"][0]["a_l"]["estimate"]
