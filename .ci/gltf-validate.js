// Prints the official glTF validator's JSON report of one .glb file (used by tests/export.rs
// through PHOTONSTORE_GLTF_VALIDATOR; .ci/run installs gltf-validator from npm).
"use strict";
const fs = require("fs");
const path = require("path");
const validator = require(process.env.GLTF_VALIDATOR_MODULE || "gltf-validator");
const file = process.argv[2];
validator
  .validateBytes(new Uint8Array(fs.readFileSync(file)), { uri: path.basename(file), maxIssues: 100 })
  .then((report) => console.log(JSON.stringify(report)))
  .catch((e) => { console.error(e); process.exit(2); });
