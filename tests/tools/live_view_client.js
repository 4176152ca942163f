// A viewer of the daemon's live view, built on Foxglove's own client (@foxglove/ws-protocol's
// FoxgloveClient over the `ws` package): connects, subscribes to TOPICS, and prints one JSON
// line per event — {"op":"serverInfo",...}, {"op":"advertise",...}, then
// {"op":"message","topic","schemaName","schemaEncoding","encoding","logTimeNs","data"(base64)}
// for each message — until it has COUNT messages of every topic, or TIMEOUT_S passes.
// Usage: NODE_PATH=<node_modules> node live_view_client.js ws://127.0.0.1:PORT COUNT TIMEOUT_S TOPIC...
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, countArg, timeoutArg, ...topics] = process.argv.slice(2);
const count = Number(countArg);
const out = (v) => process.stdout.write(JSON.stringify(v) + "\n");

// The Foxglove SDK's server speaks the spec under the subprotocol names `foxglove.sdk.v1(.1)`;
// FoxgloveClient works over any websocket with a compatible subprotocol.
const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const channels = new Map(); // subscription id -> channel
const seen = new Map(topics.map((t) => [t, 0]));

// Exits once stdout has drained: output past the pipe's 64 KiB that the reader has not yet taken
// waits in node's queue, and process.exit() alone would drop it.
let done = false;
const finish = (code) => {
  done = true;
  clearTimeout(timer);
  client.close();
  process.stdout.write("", () => process.exit(code));
};
const timer = setTimeout(() => {
  out({ op: "timeout", seen: Object.fromEntries(seen) });
  finish(2);
}, Number(timeoutArg) * 1000);

client.on("error", (e) => {
  out({ op: "error", message: String(e && e.message ? e.message : e) });
});
client.on("serverInfo", (info) => out({ op: "serverInfo", name: info.name, capabilities: info.capabilities }));
// The advertise line is printed once the subscriptions are sent: a caller may start the run then.
client.on("advertise", (chs) => {
  for (const c of chs) {
    if (seen.has(c.topic)) {
      const id = client.subscribe(c.id);
      channels.set(id, c);
    }
  }
  out({ op: "advertise", channels: chs.map((c) => ({ topic: c.topic, encoding: c.encoding, schemaName: c.schemaName, schemaEncoding: c.schemaEncoding })) });
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const c = channels.get(subscriptionId);
  if (!c || done) return;
  out({
    op: "message",
    topic: c.topic,
    schemaName: c.schemaName,
    schemaEncoding: c.schemaEncoding,
    encoding: c.encoding,
    logTimeNs: timestamp.toString(),
    data: Buffer.from(data.buffer, data.byteOffset, data.byteLength).toString("base64"),
  });
  seen.set(c.topic, seen.get(c.topic) + 1);
  if ([...seen.values()].every((n) => n >= count)) {
    finish(0);
  }
});
