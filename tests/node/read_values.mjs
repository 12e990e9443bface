// Decode the protobuf channels of an MCAP file with the official TypeScript reader (@mcap/core) and
// protobufjs, from the schemas the file carries, and print, as JSON on stdout, every field of every
// message of the topics asked for: {topic: {field: [value per message]}} (proto3 defaults included,
// nested messages as objects, bytes as base64, enums as numbers).
// Usage: node read_values.mjs FILE.mcap TOPIC...   (exit 2 on usage errors, 1 when a message cannot be read)
import { openIndexed } from "./mcap_file.mjs";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

async function main(path, topics) {
  const { reader, close } = await openIndexed(path);
  try {
    const types = new Map();
    for (const [id, channel] of reader.channelsById) {
      if (!topics.includes(channel.topic)) continue;
      const schema = reader.schemasById.get(channel.schemaId);
      if (channel.messageEncoding !== "protobuf" || schema?.encoding !== "protobuf") {
        throw new Error(`${channel.topic} is not a protobuf channel`);
      }
      const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
      types.set(id, root.lookupType(schema.name));
    }
    const out = Object.fromEntries(topics.map((t) => [t, {}]));
    for await (const message of reader.readMessages({ topics, validateCrcs: true })) {
      const type = types.get(message.channelId);
      const fields = out[reader.channelsById.get(message.channelId).topic];
      const decoded = type.toObject(type.decode(message.data), { defaults: true, longs: Number, bytes: String });
      for (const [name, value] of Object.entries(decoded)) (fields[name] ??= []).push(value);
    }
    process.stdout.write(JSON.stringify(out) + "\n");
  } finally {
    await close();
  }
}

if (process.argv.length < 4) {
  process.stderr.write("usage: node read_values.mjs FILE.mcap TOPIC...\n");
  process.exit(2);
}
main(process.argv[2], process.argv.slice(3)).catch((err) => {
  process.stderr.write(`read_values: ${process.argv[2]}: ${err.message}\n`);
  process.exit(1);
});
