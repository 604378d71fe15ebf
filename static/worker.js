// The planner's Web Worker: the same wasm as the page (its `main` finds no window and
// installs the job handler, app/src/worker.rs). Messages that arrive while the wasm loads are
// queued and replayed.
import init from "./pkg/scr-app.js";
const early = [];
self.onmessage = (e) => early.push(e);
await init();
for (const e of early) self.onmessage(e);
