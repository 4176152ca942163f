// Writes Foxglove's published JSON schemas (the npm package @foxglove/schemas) to one JSON file,
// keyed by schema name ("foxglove.RawImage", ...), for tools/check_mcap.py.
// Usage: NODE_PATH=<node_modules> node foxglove_schemas.js OUT.json
const fs = require("fs");
const schemas = require("@foxglove/schemas/jsonschema");
const version = require("@foxglove/schemas/package.json").version;
const out = { version, schemas: {} };
for (const [name, schema] of Object.entries(schemas)) {
  out.schemas[schema.title || `foxglove.${name}`] = schema;
}
fs.writeFileSync(process.argv[2], JSON.stringify(out));
