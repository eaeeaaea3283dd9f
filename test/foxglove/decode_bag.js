// Decode every message of an MCAP bag with Foxglove's own readers, as the Foxglove app does:
// @mcap/core for the file, @foxglove/rosmsg for the ros2msg schemas, and
// @foxglove/rosmsg2-serialization for the CDR messages. Prints a JSON summary; exits 1 on
// the first schema or message it cannot decode.
"use strict";
const fs = require("fs");
const { McapStreamReader } = require("@mcap/core");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");
const zstd = require("@foxglove/wasm-zstd");

async function main(path) {
  await zstd.isLoaded;
  const reader = new McapStreamReader({
    decompressHandlers: { zstd: (data, size) => zstd.decompress(data, Number(size)) },
  });
  reader.append(fs.readFileSync(path));
  const schemas = new Map();
  const channels = new Map();
  const counts = {};
  const qos = {};
  const first = {};
  for (let rec; (rec = reader.nextRecord()); ) {
    if (rec.type === "Schema") {
      const text = new TextDecoder().decode(rec.data);
      schemas.set(rec.id, { name: rec.name, reader: new MessageReader(parse(text, { ros2: true })) });
    } else if (rec.type === "Channel") {
      channels.set(rec.id, rec);
      qos[rec.topic] = rec.metadata.get("offered_qos_profiles") ?? null;
    } else if (rec.type === "Message") {
      const ch = channels.get(rec.channelId);
      const msg = schemas.get(ch.schemaId).reader.readMessage(rec.data);
      counts[ch.topic] = (counts[ch.topic] ?? 0) + 1;
      if (!(ch.topic in first)) first[ch.topic] = msg;
    }
  }
  const names = [...schemas.values()].map((s) => s.name);
  process.stdout.write(JSON.stringify({ schemas: names, counts, qos, first }, (k, v) =>
    typeof v === "bigint" ? Number(v) : v));
}

main(process.argv[2]).catch((err) => {
  process.stderr.write(`decode_bag: ${err.stack || err}\n`);
  process.exit(1);
});
