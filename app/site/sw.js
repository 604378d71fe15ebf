// The page's service worker: keeps the app and the models it has loaded, so a lab without
// internet keeps working after one visit, and a second visit fetches nothing that did not
// change. `app/build.sh` writes static/sw.js from this template with VERSION set to a hash of
// every asset: a new build is a new sw.js, the browser installs it, and its fresh cache
// replaces the old one (nothing stale survives an update).
const VERSION = "@VERSION@";
const CACHE = `scr-${VERSION}`;
// Fetched at install: what a first visit needs to run offline (the CPU build, the two
// models a first visit loads). Everything else the page fetches is kept when fetched.
const SHELL = [
  "./", "index.html", "styles.css", "worker.js?pkg=pkg",
  "pkg/scr-app.js", "pkg/scr-app_bg.wasm",
  "models/von.scrmodel", "models/koopman_abcd.scrmodel",
];
// The bridge's own endpoints are never cached: live data behind a token.
const LIVE = ["ws", "probe", "recordings"];

self.addEventListener("install", (event) => {
  event.waitUntil(caches.open(CACHE).then((c) => c.addAll(SHELL)).then(() => self.skipWaiting()));
});

self.addEventListener("activate", (event) => {
  event.waitUntil((async () => {
    for (const name of await caches.keys()) {
      if (name.startsWith("scr-") && name !== CACHE) await caches.delete(name);
    }
    await self.clients.claim();
  })());
});

function scoped(url) {
  const base = new URL(self.registration.scope);
  if (url.origin !== base.origin || !url.pathname.startsWith(base.pathname)) return null;
  return url.pathname.slice(base.pathname.length);
}

self.addEventListener("fetch", (event) => {
  const req = event.request;
  const url = new URL(req.url);
  const path = req.method === "GET" ? scoped(url) : null;
  if (path === null || LIVE.includes(path.split("/")[0])) return;
  if (req.mode === "navigate") {
    // The page itself: the network's (a new deploy is seen at once), the kept one offline.
    event.respondWith(fetch(req).catch(() => caches.match("index.html", { cacheName: CACHE })));
    return;
  }
  // Assets: this version's copy, else fetched and kept (the cache is per version). Keys are
  // whole URLs: `worker.js?pkg=pkg-webgpu` reads its query from its own URL (a module's
  // import.meta.url is the response's URL), so it must never get `worker.js?pkg=pkg`'s.
  event.respondWith((async () => {
    const cache = await caches.open(CACHE);
    const hit = await cache.match(req);
    if (hit) return hit;
    const resp = await fetch(req);
    if (resp.ok) await cache.put(req, resp.clone());
    return resp;
  })());
});
