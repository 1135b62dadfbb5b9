// tests/ecosystem/foxglove_node_client.js — an independent client: @foxglove/ws-protocol's FoxgloveClient over the `ws` package,
// schemas decoded with protobufjs from the advertised FileDescriptorSet.
// Run by the ignored test foxglove_view::a_node_ws_protocol_client_reads_the_position_batches:
//   npm install @foxglove/ws-protocol@0.8 ws protobufjs  (in some DIR), then
//   IAR_FOXGLOVE_NODE_MODULES=DIR/node_modules cargo test --test ecosystem node_ws -- --ignored
// Prints one JSON line: what it saw, or {refused: status} at the handshake.
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const protobuf = require("protobufjs");
require("protobufjs/ext/descriptor");
const url = process.argv[2];
const protocol = process.argv[3] || "foxglove.sdk.v1";
const ws = new WebSocket(url, [protocol]);
ws.on("unexpected-response", (_req, res) => {
  console.log(JSON.stringify({ refused: res.statusCode, protocol }));
  process.exit(0);
});
const client = new FoxgloveClient({ ws });
let info, channels = new Map(), seqs = [], types = new Map(), gapCount = 0;
client.on("serverInfo", (i) => (info = i));
client.on("advertise", (cs) => {
  for (const c of cs) {
    channels.set(c.id, c);
    const fds = protobuf.descriptor.FileDescriptorSet.decode(Buffer.from(c.schema, "base64"));
    types.set(c.id, protobuf.Root.fromDescriptor(fds).lookupType(c.schemaName));
  }
  const pos = [...channels.values()].find((c) => c.topic === "/iar/position");
  if (pos && !client._subscribed) {
    client._subscribed = client.subscribe(pos.id);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const pos = [...channels.values()].find((c) => c.topic === "/iar/position");
  const m = types.get(pos.id).decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  gapCount += Number(m.gapCount || 0);
  for (const s of m.samples) seqs.push(Number(s.sequence));
  if (seqs.length >= 200) {
    const consecutive = seqs.every((q, i) => i === 0 || q === seqs[i - 1] + 1);
    console.log(JSON.stringify({
      protocol,
      capabilities: info.capabilities,
      topics: [...channels.values()].map((c) => `${c.topic} ${c.schemaName} ${c.encoding}`),
      samples: seqs.length, first: seqs[0], last: seqs[seqs.length - 1], consecutive,
      increasing: seqs.every((q, i) => i === 0 || q > seqs[i - 1]), gap_count: gapCount,
      last_position_in: m.samples[m.samples.length - 1].positionIn,
    }));
    process.exit(0);
  }
});
client.on("error", (e) => { console.log(JSON.stringify({ error: String(e) })); process.exit(1); });
setTimeout(() => { console.log(JSON.stringify({ timeout: true, samples: seqs.length })); process.exit(1); }, 20000);
