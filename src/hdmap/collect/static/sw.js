// The collector's service worker: caches the page and its files so /collect opens offline
// once it has been loaded. Only GETs of those files are answered here; every request to the
// API (/v1/uploads, /v1/jobs) goes to the network untouched.
"use strict";
const CACHE = "{{cache}}";
const FILES = [{{files}}];

self.addEventListener("install", (event) => {
  event.waitUntil(caches.open(CACHE).then((c) => c.addAll(FILES)).then(() => self.skipWaiting()));
});

self.addEventListener("activate", (event) => {
  event.waitUntil(caches.keys()
    .then((keys) => Promise.all(keys.filter((k) => k !== CACHE).map((k) => caches.delete(k))))
    .then(() => self.clients.claim()));
});

self.addEventListener("fetch", (event) => {
  const url = new URL(event.request.url);
  if (event.request.method !== "GET" || url.origin !== self.location.origin) return;
  const path = url.pathname;
  if (!FILES.includes(path)) return;
  // network first (a new release shows at once), the cache when the network is gone
  event.respondWith(fetch(event.request).then((resp) => {
    if (resp.ok) {
      const copy = resp.clone();
      caches.open(CACHE).then((c) => c.put(path, copy));
    }
    return resp;
  }).catch(() => caches.match(path).then((hit) => hit || Response.error())));
});
