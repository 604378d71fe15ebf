// The planner's Web Worker: the same wasm build as the page (worker.js?pkg=pkg or
// ?pkg=pkg-webgpu; its `main` finds no window and installs the job handler,
// app/src/worker.rs). Messages that arrive while the wasm loads are queued and replayed.
const early = [];
self.onmessage = (e) => early.push(e);
const pkg = new URL(import.meta.url).searchParams.get("pkg") === "pkg-webgpu" ? "pkg-webgpu" : "pkg";
const { default: init } = await import(`./${pkg}/scr-app.js`);
await init();
for (const e of early) self.onmessage(e);
