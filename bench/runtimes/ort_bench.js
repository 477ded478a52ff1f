// The ONNX Runtime half of bench/compare_runtimes.sh: batch-1 forward of
// the exported graphs (export_onnx.py) on the window `mdf_runtime_compare
// prepare` wrote, in onnxruntime-node, one intra-op and one inter-op thread,
// every graph optimization on. Prints one JSON object per line, like
// mdf_runtime_compare time: runtime, median_ms, p10_ms, p90_ms, samples,
// rel_err / max_abs_diff against the engine's fp32 ε̂.
//
//   node ort_bench.js <node_modules dir> <prepare dir> <seconds> name=file.onnx...
//
// "ort-binding" (identity.onnx) is what one session.run costs with no work
// in it: the Node binding's share of the other rows.
'use strict';
const fs = require('fs');
const path = require('path');

async function main() {
  const [modules, dir, secondsArg, ...graphs] = process.argv.slice(2);
  const ort = require(path.join(modules, 'onnxruntime-node'));
  const version =
      require(path.join(modules, 'onnxruntime-node', 'package.json')).version;
  const seconds = Number(secondsArg);
  const meta = JSON.parse(fs.readFileSync(path.join(dir, 'input.json')));
  const readF32 = (f) => {
    const b = fs.readFileSync(path.join(dir, f));
    return new Float32Array(b.buffer, b.byteOffset, b.byteLength / 4);
  };
  const features = readF32('features.f32');
  const want = readF32('engine_fp32_eps.f32');
  const lb = fs.readFileSync(path.join(dir, 'levels.i32'));
  const levels32 = new Int32Array(lb.buffer, lb.byteOffset, lb.byteLength / 4);
  const levels = BigInt64Array.from(levels32, (v) => BigInt(v));
  const feeds = {
    features: new ort.Tensor('float32', features, [1, meta.T, meta.D]),
    levels: new ort.Tensor('int64', levels, [1, meta.T, meta.M]),
  };
  for (const spec of graphs) {
    const [name, file] = spec.split('=');
    const options = {
      executionProviders: ['cpu'],
      intraOpNumThreads: 1,
      interOpNumThreads: 1,
      executionMode: 'sequential',
      graphOptimizationLevel: 'all',
      logSeverityLevel: 3,  // Errors only.
    };
    if (process.env.MDF_ORT_OPTIMIZED_DIR) {
      options.optimizedModelFilePath =
          path.join(process.env.MDF_ORT_OPTIMIZED_DIR, `${name}.onnx`);
    }
    const session = await ort.InferenceSession.create(file, options);
    const input = {};
    for (const n of session.inputNames) input[n] = feeds[n];
    let out;
    for (let i = 0; i < 20; ++i) out = await session.run(input);
    const ms = [];
    const end = process.hrtime.bigint() + BigInt(Math.round(seconds * 1e9));
    while (ms.length < 20 || process.hrtime.bigint() < end) {
      const start = process.hrtime.bigint();
      out = await session.run(input);
      ms.push(Number(process.hrtime.bigint() - start) / 1e6);
    }
    ms.sort((a, b) => a - b);
    const at = (q) => ms[Math.floor(q * (ms.length - 1))];
    const row = {
      runtime: name,
      kernels: `onnxruntime-node ${version} cpu-1-thread`,
      median_ms: at(0.5),
      p10_ms: at(0.1),
      p90_ms: at(0.9),
      samples: ms.length,
    };
    if (name !== 'ort-binding') {
      const got = out[session.outputNames[0]].data;
      let num = 0, den = 0, maxAbs = 0;
      for (let i = 0; i < want.length; ++i) {
        const d = got[i] - want[i];
        num += d * d;
        den += want[i] * want[i];
        maxAbs = Math.max(maxAbs, Math.abs(d));
      }
      row.rel_err = Math.sqrt(num / den);
      row.max_abs_diff = maxAbs;
    }
    console.log(JSON.stringify(row));
    await session.release();
  }
}

main().catch((e) => {
  console.error(`ort_bench: ${e.stack || e}`);
  process.exit(1);
});
