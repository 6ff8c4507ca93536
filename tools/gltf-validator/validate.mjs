#!/usr/bin/env node
// Validate a .glb/.gltf file with the Khronos glTF validator.
// Usage: node validate.mjs FILE.glb
// Prints the validator's JSON report on stdout; exits 0 when numErrors == 0, 1 when the
// asset has errors, 2 on bad usage or when the file cannot be read/parsed.
import { readFile } from 'node:fs/promises';
import path from 'node:path';
import * as validator from 'gltf-validator';

async function main(argv) {
  if (argv.length !== 1) {
    console.error('usage: node validate.mjs FILE.glb');
    return 2;
  }
  const file = argv[0];
  let bytes;
  try {
    bytes = new Uint8Array(await readFile(file));
  } catch (err) {
    console.error(`validate.mjs: cannot read ${file}: ${err.message}`);
    return 2;
  }
  const dir = path.dirname(path.resolve(file));
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 200,
    externalResourceFunction: (uri) =>
      readFile(path.resolve(dir, decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
  });
  console.log(JSON.stringify(report, null, 2));
  return report.issues.numErrors === 0 ? 0 : 1;
}

main(process.argv.slice(2)).then(
  (code) => { process.exitCode = code; },
  (err) => { console.error(`validate.mjs: ${err}`); process.exitCode = 2; },
);
