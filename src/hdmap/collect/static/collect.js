// The phone collector: records a native session bundle (docs/bundle-format.md) in the
// browser's IndexedDB as it goes, zips it with fflate and uploads it with tus-js-client.
//
// Frames are JPEG stills grabbed from the camera's <video> at a few per second (not
// MediaRecorder video: a browser's WebM/MP4 chunks carry no per-frame times the bundle can
// use and may not decode on the server); each is stamped with requestVideoFrameCallback's
// captureTime where the browser gives it, else the time the frame was drawn.
// Every sample is on one clock: performance.timeOrigin + a DOMHighResTimeStamp, in Unix ns.
"use strict";
(function () {
  const O = self.hdmapOrientation;
  const APP_VERSION = "hdmap-collect 0.1.0";
  const KEY_STORAGE = "hdmap.collect.key";
  const DEVICE_STORAGE = "hdmap.collect.device";
  const SETTINGS_STORAGE = "hdmap.collect.settings";
  const CHUNK_BYTES = (self.hdmapCollectChunkBytes || 256 * 1024);
  const FLUSH_MS = 1000;
  const TERMINAL = ["succeeded", "failed", "cancelled"];
  const STATIC = "/collect/static";
  let texts = {};  // problem code -> {message, fix} (codes.json, shared with docs/collect.md)
  const $ = (id) => document.getElementById(id);
  const nowMs = () => performance.timeOrigin + performance.now();

  // ---------------------------------------------------------------- IndexedDB
  // sessions {id, state, ...}; chunks [session, stream, seq] -> text; frames [session, index]
  // -> JPEG blob; zips session -> the finished zip
  let dbPromise = null;
  function db() {
    if (!dbPromise) {
      dbPromise = new Promise((resolve, reject) => {
        const req = indexedDB.open("hdmap-collect", 1);
        req.onupgradeneeded = () => {
          const d = req.result;
          d.createObjectStore("sessions", {keyPath: "id"});
          d.createObjectStore("chunks", {keyPath: ["session", "stream", "seq"]});
          d.createObjectStore("frames", {keyPath: ["session", "index"]});
          d.createObjectStore("zips", {keyPath: "session"});
        };
        req.onsuccess = () => resolve(req.result);
        req.onerror = () => reject(req.error);
      });
    }
    return dbPromise;
  }
  function tx(store, mode, fn) {
    return db().then((d) => new Promise((resolve, reject) => {
      const t = d.transaction(store, mode);
      let out;
      const r = fn(t.objectStore(store));
      if (r) r.onsuccess = () => { out = r.result; };
      t.oncomplete = () => resolve(out);
      t.onerror = () => reject(t.error);
      t.onabort = () => reject(t.error || new Error("IndexedDB transaction aborted"));
    }));
  }
  const put = (store, value) => tx(store, "readwrite", (s) => s.put(value));
  const get = (store, key) => tx(store, "readonly", (s) => s.get(key));
  const getAll = (store, range) => tx(store, "readonly", (s) => s.getAll(range));
  const del = (store, keyOrRange) => tx(store, "readwrite", (s) => s.delete(keyOrRange));
  const sessionRange = (id) => IDBKeyRange.bound([id], [id, []]);
  async function patchSession(id, fields) {
    const rec = await get("sessions", id);
    if (!rec) return null;
    Object.assign(rec, fields);
    await put("sessions", rec);
    renderSessions();
    return rec;
  }

  // ---------------------------------------------------------------- settings
  function key() { return localStorage.getItem(KEY_STORAGE) || ""; }
  function deviceId() {
    let id = localStorage.getItem(DEVICE_STORAGE);
    if (!id) {
      id = "browser-" + crypto.randomUUID().slice(0, 8);
      localStorage.setItem(DEVICE_STORAGE, id);
    }
    return id;
  }
  function settings() {
    return {mount: $("mount").value, fov_deg: Number($("fov").value) || 66,
            fps: Math.min(10, Math.max(0.5, Number($("fps").value) || 2)),
            height_m: Number($("height").value) || 1.4};
  }
  function loadSettings() {
    try {
      const s = JSON.parse(localStorage.getItem(SETTINGS_STORAGE) || "null");
      if (s) {
        $("mount").value = s.mount; $("fov").value = s.fov_deg; $("fps").value = s.fps;
        $("height").value = s.height_m;
        return;
      }
    } catch (e) {
      console.warn("settings unreadable, defaults used", e);
    }
    const angle = screen.orientation ? screen.orientation.angle : 0;
    $("mount").value = O.mountFromScreenAngle(angle);
  }
  function showKey() {
    $("key-state").textContent = key() ? "key saved on this phone (" + key().slice(0, 8) +
      "...)" : "no key yet: recordings wait on this phone until you paste or scan one";
  }
  // The key as a person gives it: pasted, scanned from a QR code or in the address. Either
  // the bare key or a URL whose fragment holds it (https://HOST/collect#key=KEY); "" if none.
  function keyFromText(text) {
    text = (text || "").trim();
    if (/^https?:\/\//i.test(text) || text.startsWith("#")) {
      const hash = text.indexOf("#");
      if (hash < 0) return "";
      return (new URLSearchParams(text.slice(hash + 1)).get("key") || "").trim();
    }
    return /\s/.test(text) ? "" : text;
  }
  function saveKey(k) {
    if (!k) return false;
    localStorage.setItem(KEY_STORAGE, k);
    showKey();
    return true;
  }
  // What the page says about a problem code: the message and what to do (codes.json)
  function explain(code) {
    const t = Object.hasOwn(texts, code) ? texts[code] : null;
    return t ? t.message + " " + t.fix : "The server answered " + code + ".";
  }
  // Ask the server whether a key works before keeping it: a key it refuses (unknown,
  // revoked) or one that cannot upload is not saved; offline, it is saved unchecked.
  // Resolves true when the key was saved.
  async function checkAndSaveKey(k) {
    if (!k) return false;
    let r = null;
    try {
      r = await fetch(location.origin + "/viewer/whoami",
                      {headers: {Authorization: "Bearer " + k}, cache: "no-store"});
    } catch (e) {
      console.warn("key check: network", e);
    }
    const state = $("key-state");
    if (r === null) {
      saveKey(k);
      state.textContent += " - not checked: the server cannot be reached now";
      return true;
    }
    if (r.status === 401 || r.status === 403) {
      const code = problemCode(await r.text()) || (r.status === 401 ? "auth.invalid_key" : "auth.forbidden");
      state.textContent = "Key not saved. " + explain(code);
      state.className = "hint error";
      state.dataset.code = code;
      return false;
    }
    const who = r.ok ? await r.json() : {};
    if (who.role && who.role !== "device" && who.role !== "admin") {
      state.textContent = "Key not saved. " + explain("auth.forbidden");
      state.className = "hint error";
      state.dataset.code = "auth.forbidden";
      return false;
    }
    saveKey(k);
    state.className = "hint";
    delete state.dataset.code;
    if (who.role) {
      state.textContent += " - accepted by the server (" + who.role +
        (who.device_id ? ", device " + who.device_id : "") + ")";
    }
    return true;
  }
  // /collect#key=KEY (a QR code of that URL, scanned with the camera app) sets the key: the
  // fragment never leaves the phone (browsers do not send it to the server), and it is taken
  // out of the address at once, so the key is not left in the history or a bookmark
  function keyFromFragment() {
    if (!location.hash) return false;
    const params = new URLSearchParams(location.hash.slice(1));
    if (!params.has("key")) return false;
    const k = (params.get("key") || "").trim();
    params.delete("key");
    const rest = params.toString();
    history.replaceState(history.state, "", location.pathname + location.search +
                         (rest ? "#" + rest : ""));
    if (!k) return false;
    saveKey(k);
    setStatus("Device key set from the link.");
    // then asked of the server: a key it refuses is not kept
    checkAndSaveKey(k).then((ok) => {
      if (!ok && key() === k) localStorage.removeItem(KEY_STORAGE);
    });
    return true;  // init's resumeAll (or the hashchange handler's) then uploads with it
  }

  // "Scan key": a QR code read with the rear camera, where the browser has BarcodeDetector
  // (Android Chrome); elsewhere the phone's camera app opens the QR code's /collect#key= URL
  let scanning = null;
  async function setUpScan() {
    if (!("BarcodeDetector" in self) || !self.isSecureContext || !navigator.mediaDevices) return;
    try {
      const formats = await BarcodeDetector.getSupportedFormats();
      if (!formats.includes("qr_code")) return;
    } catch (e) {
      return;
    }
    $("key-scan").hidden = false;
    $("key-scan").addEventListener("click", () => (scanning ? stopScan("") : scanKey()));
  }
  function stopScan(text) {
    if (!scanning) return;
    clearTimeout(scanning.timer);
    if (scanning.stream) scanning.stream.getTracks().forEach((t) => t.stop());
    $("scan-video").srcObject = null;
    $("scan-video").hidden = true;
    $("key-scan").textContent = "Scan key";
    scanning = null;
    if (text) setStatus(text, true);
  }
  async function scanKey() {
    if (scanning || rec) return;
    const mine = scanning = {stream: null, timer: null};
    $("key-scan").textContent = "Cancel scan";
    let stream;
    try {
      stream = await navigator.mediaDevices.getUserMedia({audio: false, video: {
        facingMode: {ideal: "environment"}}});
    } catch (e) {
      if (scanning === mine) stopScan("No camera for the scan: " + (e.name || e));
      return;
    }
    if (scanning !== mine) { stream.getTracks().forEach((t) => t.stop()); return; }  // cancelled
    mine.stream = stream;
    const video = $("scan-video");
    const detector = new BarcodeDetector({formats: ["qr_code"]});
    video.srcObject = stream;
    video.hidden = false;
    setStatus("Point the camera at the key's QR code.");
    await video.play().catch(() => {});
    const deadline = Date.now() + 60000;
    const look = async () => {
      if (scanning !== mine) return;
      if (Date.now() > deadline) { stopScan("No QR code with a key seen: paste the key instead."); return; }
      let codes = [];
      try { codes = await detector.detect(video); } catch (e) { console.warn("scan", e); }
      if (scanning !== mine) return;
      for (const c of codes) {
        const k = keyFromText(c.rawValue);
        if (k.startsWith("hdm_")) {  // a key (they all read hdm_...), not any QR code about
          stopScan("");
          setStatus("Device key scanned.");
          if (await checkAndSaveKey(k)) resumeAll();
          return;
        }
      }
      mine.timer = setTimeout(look, 250);
    };
    look();
  }

  function setStatus(text, isError) {
    $("status").textContent = text;
    $("status").className = isError ? "error" : "";
  }

  // ---------------------------------------------------------------- recording
  let rec = null;  // the recording in progress

  function line(stream, t, text) {
    // one clock; rows strictly increasing per stream (duplicates are a bundle error)
    if (t <= (rec.lastT[stream] || 0)) return false;
    rec.lastT[stream] = t;
    rec.lines[stream].push(text);
    rec.bytes += text.length;
    return true;
  }

  async function flush() {
    if (!rec) return;
    const writes = [];
    for (const stream of Object.keys(rec.lines)) {
      const lines = rec.lines[stream];
      if (!lines.length) continue;
      rec.lines[stream] = [];
      const seq = rec.seq[stream] = (rec.seq[stream] || 0) + 1;
      writes.push(put("chunks", {session: rec.id, stream: stream, seq: seq,
                                 text: lines.join("")}));
    }
    writes.push(patchSession(rec.id, {bytes: rec.bytes, frames: rec.frameCount,
                                      seconds: (nowMs() - rec.t0) / 1000,
                                      browser: rec.browser, alive_at: Date.now()}));
    await Promise.all(writes);
  }

  function onPosition(p) {
    if (!rec) return;
    const c = p.coords;
    // the fix's own time (wall clock) moved onto the one clock; a fix from before the
    // recording (the browser's last known position) is not part of it; a time in the
    // future (the wall clock jumped) is replaced by the arrival time
    let t = p.timestamp - rec.wallMinusPerf;
    const arrived = nowMs();
    if (!isFinite(t) || t > arrived + 1000) t = arrived;
    $("accuracy").textContent = "+-" + c.accuracy.toFixed(1) + " m";
    if (t < rec.t0 - 1000) return;
    let alt = c.altitude;
    if (alt === null || !isFinite(alt)) {
      rec.browser.altitude_missing_rows += 1;
      alt = rec.lastAlt === null ? 0 : rec.lastAlt;
    } else {
      rec.lastAlt = alt;
    }
    const opt = (v, digits) => (v === null || v === undefined || !isFinite(v)) ? ""
      : v.toFixed(digits);
    const ok = line("gnss", t, [O.nsFromMs(t), c.latitude.toFixed(9), c.longitude.toFixed(9),
      alt.toFixed(3), c.accuracy.toFixed(2), opt(c.altitudeAccuracy, 2), opt(c.speed, 3),
      opt(c.heading, 2), "browser"].join(",") + "\n");
    if (!ok) return;
    let speed = c.speed;
    if ((speed === null || !isFinite(speed)) && rec.lastFix) {
      const dt = (t - rec.lastFix.t) / 1000;
      if (dt > 0) speed = haversineM(rec.lastFix.lat, rec.lastFix.lon, c.latitude, c.longitude) / dt;
    }
    rec.lastFix = {t: t, lat: c.latitude, lon: c.longitude};
    rec.gnssCount += 1;
    $("speed").textContent = speed === null || !isFinite(speed) ? "-"
      : (speed * 3.6).toFixed(0) + " km/h";
  }

  function haversineM(lat1, lon1, lat2, lon2) {
    const r = Math.PI / 180, a = Math.sin((lat2 - lat1) * r / 2) ** 2 +
      Math.cos(lat1 * r) * Math.cos(lat2 * r) * Math.sin((lon2 - lon1) * r / 2) ** 2;
    return 2 * 6371008.8 * Math.asin(Math.sqrt(a));
  }

  function orientationRow(t, q) {
    if (!rec || !q) return;
    line("orientation", t, O.nsFromMs(t) + "," + q.map((v) => v.toFixed(9)).join(",") + "\n");
  }

  function accelRow(t, x, y, z) {
    if (!rec || x === null || !isFinite(x) || !isFinite(y) || !isFinite(z)) return;
    line("accel", t, O.nsFromMs(t) + "," + x.toFixed(5) + "," + y.toFixed(5) + "," +
      z.toFixed(5) + "\n");
  }

  // The first orientation source that gives a reading within a second, in order:
  // AbsoluteOrientationSensor, deviceorientationabsolute, deviceorientation with
  // webkitCompassHeading (iOS), then relative deviceorientation (no north: flagged).
  function startOrientation() {
    const tryEvents = () => new Promise((resolve) => {
      const handlers = [];
      const stop = () => handlers.forEach(([n, h]) => removeEventListener(n, h));
      const listen = (name, h) => { handlers.push([name, h]); addEventListener(name, h); };
      let chosen = null;
      const pick = (source, name, handler) => {
        if (chosen) return;
        chosen = source;
        stop();
        addEventListener(name, handler);
        resolve({source: source, stop: () => removeEventListener(name, handler)});
      };
      const absHandler = (e) => {
        if (e.alpha === null) return;
        orientationRow(performance.timeOrigin + e.timeStamp, O.quatFromEuler(e.alpha, e.beta, e.gamma));
      };
      const iosHandler = (e) => {
        if (typeof e.webkitCompassHeading !== "number" || e.beta === null) return;
        orientationRow(performance.timeOrigin + e.timeStamp,
          O.quatFromEuler(O.alphaFromCompass(e.webkitCompassHeading), e.beta, e.gamma));
      };
      const relHandler = (e) => {
        if (e.alpha === null) return;
        orientationRow(performance.timeOrigin + e.timeStamp, O.quatFromEuler(e.alpha, e.beta, e.gamma));
      };
      listen("deviceorientationabsolute", (e) => {
        if (e.alpha !== null) pick("deviceorientationabsolute", "deviceorientationabsolute", absHandler);
      });
      listen("deviceorientation", (e) => {
        if (typeof e.webkitCompassHeading === "number") pick("webkitCompassHeading", "deviceorientation", iosHandler);
        else if (e.absolute && e.alpha !== null) pick("deviceorientation-absolute", "deviceorientation", absHandler);
      });
      setTimeout(() => {
        if (chosen) return;
        stop();
        addEventListener("deviceorientation", relHandler);
        resolve({source: "deviceorientation-relative",
                 stop: () => removeEventListener("deviceorientation", relHandler)});
      }, 1500);
    });
    if (typeof AbsoluteOrientationSensor !== "function") return tryEvents();
    return new Promise((resolve) => {
      let s;
      let settled = false;
      const fallBack = () => {
        if (settled) return;
        settled = true;
        try { s.stop(); } catch (e) { console.warn("sensor stop", e); }
        tryEvents().then(resolve);
      };
      try {
        s = new AbsoluteOrientationSensor({frequency: 30, referenceFrame: "device"});
      } catch (e) {
        tryEvents().then(resolve);
        return;
      }
      s.addEventListener("reading", () => {
        orientationRow(performance.timeOrigin + s.timestamp, O.quatFromSensor(s.quaternion));
        if (!settled) {
          settled = true;
          resolve({source: "AbsoluteOrientationSensor", stop: () => s.stop()});
        }
      });
      s.addEventListener("error", (e) => {
        console.warn("AbsoluteOrientationSensor:", e.error && e.error.name);
        fallBack();
      });
      s.start();
      setTimeout(fallBack, 1000);
    });
  }

  function startAccel() {
    if (typeof Accelerometer === "function") {
      try {
        const a = new Accelerometer({frequency: 30});
        a.addEventListener("reading", () =>
          accelRow(performance.timeOrigin + a.timestamp, a.x, a.y, a.z));
        a.addEventListener("error", (e) => console.warn("Accelerometer:", e.error && e.error.name));
        a.start();
        let motion = null;
        const fallback = setTimeout(() => {  // no reading: devicemotion instead
          if (rec && !rec.lastT.accel) { a.stop(); motion = startMotion(); }
        }, 1500);
        return {source: "Accelerometer",
                stop: () => { clearTimeout(fallback); a.stop(); if (motion) motion.stop(); }};
      } catch (e) {
        console.warn("Accelerometer unavailable", e);
      }
    }
    return startMotion();
  }
  function startMotion() {
    const h = (e) => {
      const g = e.accelerationIncludingGravity;
      if (g) accelRow(performance.timeOrigin + e.timeStamp, g.x, g.y, g.z);
    };
    addEventListener("devicemotion", h);
    if (rec) rec.browser.accel_source = "devicemotion";
    return {source: "devicemotion", stop: () => removeEventListener("devicemotion", h)};
  }

  async function wakeLock() {
    if (!("wakeLock" in navigator)) { $("wake").textContent = "no wake lock in this browser"; return null; }
    try {
      const lock = await navigator.wakeLock.request("screen");
      $("wake").textContent = "kept on";
      lock.addEventListener("release", () => {
        // the browser lets go of it when the page is hidden (and may for low battery): the
        // recording forgets it, so that the visibilitychange handler asks again
        if (rec && rec.lock === lock) rec.lock = null;
        if (rec) $("wake").textContent = "released";
      });
      return lock;
    } catch (e) {
      $("wake").textContent = "wake lock refused (" + e.name + ")";
      return null;
    }
  }

  function startFrames(video, canvas) {
    const ctx2d = canvas.getContext("2d");
    const periodMs = 1000 / rec.settings.fps;
    let pending = false;
    const grab = (t, timing) => {
      if (!rec || pending || t - rec.lastFrameT < periodMs - 8) return;
      pending = true;
      rec.lastFrameT = t;
      ctx2d.drawImage(video, 0, 0, canvas.width, canvas.height);
      const r = rec;
      canvas.toBlob((blob) => {
        pending = false;
        if (!blob || r !== rec) return;
        const index = r.frameCount++;
        const file = "frames/" + String(index).padStart(6, "0") + ".jpg";
        if (!line("frames", t, O.nsFromMs(t) + "," + file + "\n")) { r.frameCount--; return; }
        r.bytes += blob.size;
        // frame_timing names the capture time only if every frame had one; the others count
        if (timing === "requestVideoFrameCallback.captureTime") {
          if (r.browser.frame_timing === "none") r.browser.frame_timing = timing;
        } else {
          r.browser.frame_timing = timing;
          r.browser.frames_without_capture_time += 1;
        }
        put("frames", {session: r.id, index: index, blob: blob}).catch((e) =>
          setStatus("could not store a frame: " + e, true));
      }, "image/jpeg", 0.85);
    };
    if ("requestVideoFrameCallback" in HTMLVideoElement.prototype) {
      const onFrame = (now, meta) => {
        if (!rec) return;
        const capture = typeof meta.captureTime === "number" && meta.captureTime > 0;
        grab(performance.timeOrigin + (capture ? meta.captureTime : now),
             capture ? "requestVideoFrameCallback.captureTime" : "requestVideoFrameCallback.now");
        video.requestVideoFrameCallback(onFrame);
      };
      video.requestVideoFrameCallback(onFrame);
      return {stop: () => {}};
    }
    const timer = setInterval(() => grab(nowMs(), "performance.now"), periodMs / 2);
    return {stop: () => clearInterval(timer)};
  }

  async function askPermissions() {
    // iOS 13+: motion and orientation only through requestPermission inside the tap's
    // handler: both asked at once, before anything is awaited (an await ends the gesture)
    const asks = [self.DeviceOrientationEvent, self.DeviceMotionEvent]
      .filter((E) => E && typeof E.requestPermission === "function")
      .map((E) => E.requestPermission());
    for (const answer of await Promise.all(asks)) {
      if (answer !== "granted") throw new Error("motion and orientation permission " + answer);
    }
    if (navigator.permissions) {
      for (const name of ["accelerometer", "gyroscope", "magnetometer"]) {
        try { await navigator.permissions.query({name: name}); } catch (e) { /* not a known name here */ }
      }
    }
  }

  function insecure() {
    // camera, location and motion sensors exist only in a secure context (HTTPS, localhost)
    if (self.isSecureContext && navigator.mediaDevices) return false;
    setStatus("This page needs HTTPS for the camera and sensors: open it as https://" +
              location.host + location.pathname + " (see the README).", true);
    return true;
  }

  async function start() {
    if (rec || insecure()) return;
    stopScan("");  // the camera is the recording's now
    const permissions = askPermissions();  // first, while the tap still counts (iOS)
    $("start").disabled = true;
    const s = settings();
    localStorage.setItem(SETTINGS_STORAGE, JSON.stringify(s));
    try {
      await permissions;
      if (navigator.storage && navigator.storage.persist) navigator.storage.persist();
      const stream = await navigator.mediaDevices.getUserMedia({audio: false, video: {
        facingMode: {ideal: "environment"}, width: {ideal: 1280}, height: {ideal: 720}}});
      const video = $("preview");
      video.srcObject = stream;
      await video.play();
      if (!video.videoWidth) await new Promise((r) => video.addEventListener("loadedmetadata", r, {once: true}));
      const track = stream.getVideoTracks()[0];
      const trackSettings = Object.assign({}, track.getSettings());
      delete trackSettings.deviceId;  // identifiers of this phone: not needed by the map
      delete trackSettings.groupId;
      const width = video.videoWidth, height = video.videoHeight;
      const canvas = document.createElement("canvas");
      canvas.width = width; canvas.height = height;
      const id = crypto.randomUUID();
      const t0 = nowMs();
      rec = {id: id, t0: t0, settings: s, stream: stream, lines: {gnss: [], orientation: [],
             accel: [], frames: []}, lastT: {}, seq: {}, bytes: 0, frameCount: 0,
             gnssCount: 0, lastFrameT: 0, lastAlt: null, lastFix: null,
             wallMinusPerf: Date.now() - nowMs(), stops: [],
             browser: {user_agent: navigator.userAgent.slice(0, 200), orientation_source: "none",
                       frame_timing: "none", accel_source: "Accelerometer",
                       intrinsics: "estimated_from_fov", fov_deg: s.fov_deg,
                       track_settings: trackSettings,
                       screen_orientation: screen.orientation ? screen.orientation.type : "unknown",
                       altitude_missing_rows: 0, frames_without_capture_time: 0}};
      const manifest = {
        format: "hdmap-bundle", format_version: 1, session_id: id,
        device: {id: deviceId(), model: (navigator.userAgentData && navigator.userAgentData.platform) || navigator.platform || "browser",
                 os: navigator.userAgent.slice(0, 200), app_version: APP_VERSION},
        start_time_utc: new Date(t0).toISOString().replace(/\.\d+Z$/, "Z"),
        time_base: "unix_ns",
        sensors: {format: "native", orientation: {convention: "quat_enu_from_body", heading_reference: "magnetic"}},
        camera: {mount: s.mount, clock_offset_ns: 0, height_m: s.height_m},
      };
      await put("sessions", {id: id, state: "recording", created: new Date(t0).toISOString(),
                             manifest: manifest, intrinsics: O.intrinsics(width, height, s.fov_deg),
                             bytes: 0, frames: 0, seconds: 0, browser: rec.browser});
      document.body.classList.add("recording");
      $("stop").disabled = false;
      // a refusal is shown at once; other errors (no fix yet, a timeout) only when no fix
      // has come for 5 s (the ticker below): browsers report them between good fixes too
      const watch = navigator.geolocation.watchPosition(onPosition, (e) => {
        if (rec && e.code === 1) setStatus("Location refused: allow it for this site.", true);
      }, {enableHighAccuracy: true, maximumAge: 0, timeout: 30000});
      rec.stops.push(() => navigator.geolocation.clearWatch(watch));
      const orient = await startOrientation();
      rec.browser.orientation_source = orient.source;
      $("orientation-source").textContent = orient.source;
      rec.stops.push(orient.stop);
      const acc = startAccel();
      rec.stops.push(acc.stop);
      rec.stops.push(startFrames(video, canvas).stop);
      const lock = await wakeLock();
      if (!rec.lock && lock && !lock.released) rec.lock = lock;
      const flusher = setInterval(() => flush().catch((e) => setStatus("storage: " + e, true)), FLUSH_MS);
      const ticker = setInterval(() => {
        $("seconds").textContent = ((nowMs() - t0) / 1000).toFixed(0) + " s";
        $("megabytes").textContent = (rec.bytes / 1e6).toFixed(1) + " MB";
        $("frames").textContent = String(rec.frameCount);
        const quiet = nowMs() - (rec.lastFix ? rec.lastFix.t : t0);
        $("accuracy").dataset.stale = String(quiet > 5000);
        if (quiet > 5000) $("accuracy").textContent = "no fix for " + (quiet / 1000).toFixed(0) + " s";
      }, 250);
      rec.stops.push(() => { clearInterval(flusher); clearInterval(ticker); });
      setStatus(orient.source === "deviceorientation-relative"
        ? "Recording, but this browser gives no absolute heading: the bundle will be refused."
        : "Recording. Keep this page open; everything is saved on the phone as it goes.",
        orient.source === "deviceorientation-relative");
      renderSessions();
    } catch (e) {
      setStatus("Could not start: " + (e.name ? e.name + ": " : "") + e.message, true);
      if (rec) await stopRecording(false);
      $("start").disabled = false;
    }
  }

  async function stopRecording(finish) {
    const r = rec;
    if (!r) return;
    r.stops.forEach((f) => { try { f(); } catch (e) { console.warn("stop", e); } });
    r.stream.getTracks().forEach((t) => t.stop());
    if (r.lock) r.lock.release().catch(() => {});
    // a JPEG still being encoded lands within a moment
    await new Promise((res) => setTimeout(res, 300));
    await flush();
    rec = null;
    $("preview").srcObject = null;
    document.body.classList.remove("recording");
    $("stop").disabled = true;
    $("start").disabled = false;
    $("wake").textContent = "-";
    await patchSession(r.id, {state: "stopped", ended: new Date().toISOString()});
    if (finish) {
      setStatus("Stopped: " + r.frameCount + " frames, " + r.gnssCount + " fixes. Packing the bundle...");
      await finishSession(r.id);
    }
  }

  // ---------------------------------------------------------------- bundle
  async function buildZip(id) {
    const s = await get("sessions", id);
    const enc = new TextEncoder();
    const files = {};
    const streams = {gnss: "t_ns,lat_deg,lon_deg,height_m,h_acc_m,v_acc_m,speed_mps,bearing_deg,provider\n",
                     orientation: "t_ns,qw,qx,qy,qz\n", accel: "t_ns,x,y,z\n", frames: "t_ns,file\n"};
    const chunks = await getAll("chunks", sessionRange(id));
    const text = {gnss: [], orientation: [], accel: [], frames: []};
    chunks.sort((a, b) => a.seq - b.seq).forEach((c) => text[c.stream].push(c.text));
    const manifest = Object.assign({}, s.manifest, {browser: s.browser});
    const opts = {level: 6, mtime: new Date("2020-01-01T00:00:00Z")};
    files["manifest.json"] = [enc.encode(JSON.stringify(manifest, null, 2) + "\n"), opts];
    files["intrinsics.json"] = [enc.encode(JSON.stringify(s.intrinsics, null, 2) + "\n"), opts];
    for (const name of Object.keys(streams)) {
      // optional streams with no rows are left out (an empty accel.csv is only noise)
      if (name === "accel" && !text.accel.length) continue;
      files[name + ".csv"] = [enc.encode(streams[name] + text[name].join("")), opts];
    }
    const frames = await getAll("frames", sessionRange(id));
    const named = new Set(text.frames.join("").split("\n").filter(Boolean).map((l) => l.split(",")[1]));
    for (const f of frames) {
      const file = "frames/" + String(f.index).padStart(6, "0") + ".jpg";
      if (!named.has(file)) continue;  // a frame stored after its row was lost: skip
      files[file] = [new Uint8Array(await f.blob.arrayBuffer()), {level: 0, mtime: opts.mtime}];
    }
    const zipped = fflate.zipSync(files);
    const digest = new Uint8Array(await crypto.subtle.digest("SHA-256", zipped));
    const sha256 = Array.from(digest, (b) => b.toString(16).padStart(2, "0")).join("");
    const rows = (name) => text[name].join("").split("\n").filter(Boolean).length;
    const fixes = rows("gnss"), orientations = rows("orientation");
    return {blob: new Blob([zipped], {type: "application/zip"}), sha256: sha256,
            frames: named.size, fixes: fixes, orientations: orientations,
            orientationSource: (s.browser || {}).orientation_source};
  }

  const finishing = {};
  async function finishSession(id) {
    if (finishing[id]) return;
    finishing[id] = true;
    try {
      const t = performance.now();
      const z = await buildZip(id);
      const zipMs = performance.now() - t;
      await put("zips", {session: id, blob: z.blob});
      const problems = precheck(z);
      await patchSession(id, {state: problems.length ? "held" : "zipped", sha256: z.sha256,
                              zip_bytes: z.blob.size, frames: z.frames, fixes: z.fixes,
                              problems: problems, zip_ms: Math.round(zipMs)});
      // the zip holds everything now: the rows and frames go
      await del("chunks", sessionRange(id));
      await del("frames", sessionRange(id));
      if (problems.length) {
        setStatus("Not uploaded: the server would refuse this recording. " +
                  problems.map(explain).join(" "), true);
        return;
      }
      setStatus("Bundle ready (" + (z.blob.size / 1e6).toFixed(1) + " MB).");
    } finally {
      delete finishing[id];
    }
    await upload(id);
  }

  // What the server's validation would refuse, known on the phone before any byte is sent
  // (the same codes as hdmap validate: docs/bundle-format.md)
  // the orientation sources with north (hdmap.bundle.browser.ABSOLUTE_SOURCES; a test
  // keeps the two lists equal)
  const ABSOLUTE_SOURCES = ["AbsoluteOrientationSensor", "deviceorientationabsolute",
                            "deviceorientation-absolute", "webkitCompassHeading"];
  function precheck(z) {
    const out = [];
    if (z.orientations === 0) out.push("orientation.empty");
    else if (!ABSOLUTE_SOURCES.includes(z.orientationSource)) {
      out.push("browser.orientation_not_absolute");
    }
    if (z.fixes === 0) out.push("gnss.empty");  // one provider ("browser") writes them all
    else if (z.fixes === 1) out.push("gnss.too_few_fixes");
    return out;
  }

  // ---------------------------------------------------------------- upload
  const active = {};  // session id -> tus.Upload in flight
  let retryTimer = null;

  function authHeaders() { return {Authorization: "Bearer " + key()}; }

  async function upload(id) {
    if (active[id]) return;
    if (!key()) { setStatus("Paste or scan your device key to upload the recordings."); return; }
    const s = await get("sessions", id);
    const z = await get("zips", id);
    if (!s || !z) return;
    if (s.state === "held" && !s.force) return;  // the person decides (upload anyway)
    const up = new tus.Upload(z.blob, {
      endpoint: location.origin + "/v1/uploads",
      chunkSize: CHUNK_BYTES,
      retryDelays: [0, 1000, 2000, 3000, 5000],
      headers: authHeaders(),
      metadata: {session_id: id, sha256: s.sha256, filename: id + ".zip"},
      fingerprint: () => Promise.resolve("hdmap-collect::" + id + "::" + s.sha256),
      storeFingerprintForResuming: true,
      removeFingerprintOnSuccess: true,
      onUploadUrlAvailable: () => patchSession(id, {upload_url: up.url}),
      onProgress: (sent, total) => {
        const li = document.querySelector('li[data-session="' + id + '"] progress');
        if (li) { li.max = total; li.value = sent; }
        const p = document.querySelector('li[data-session="' + id + '"]');
        if (p) p.dataset.sent = String(sent);
      },
      onSuccess: () => {
        delete active[id];
        uploaded(id, up.url).catch((e) => setStatus("upload finished, job unknown: " + e, true));
      },
      onError: (err) => {
        delete active[id];
        const status = err.originalResponse ? err.originalResponse.getStatus() : 0;
        const body = err.originalResponse ? err.originalResponse.getBody() : "";
        if (status === 401 || status === 403) {
          // the key, not the recording: it uploads once a working key is saved
          const code = problemCode(body) || (status === 401 ? "auth.invalid_key" : "auth.forbidden");
          patchSession(id, {state: "needs_key", error: status + " " + code, key_tried: key()});
          setStatus("Upload refused for the key. " + explain(code), true);
          return;
        }
        if (status >= 400 && status < 500 && status !== 409 && status !== 423 && status !== 429) {
          patchSession(id, {state: "refused", error: status + " " + problemCode(body)});
          setStatus("The server refused the upload: " + status + " " + problemCode(body), true);
          return;
        }
        patchSession(id, {state: "waiting", error: navigator.onLine ? "network error" : "offline"});
        setStatus(navigator.onLine ? "Upload interrupted; retrying." :
          "Offline: the upload resumes when the network is back.");
        scheduleRetry(3000);
      },
    });
    active[id] = up;
    await patchSession(id, {state: "uploading", error: null});
    const previous = await up.findPreviousUploads();
    if (previous.length) up.resumeFromPreviousUpload(previous[0]);
    up.start();
  }

  function problemCode(body) {
    try { return JSON.parse(body).code || ""; } catch (e) { return ""; }
  }

  function scheduleRetry(ms) {
    if (retryTimer) return;
    retryTimer = setTimeout(() => { retryTimer = null; resumeAll(); }, ms);
  }

  async function uploaded(id, url) {
    const r = await fetch(url, {headers: authHeaders()});
    const doc = r.ok ? await r.json() : {};
    await patchSession(id, {state: "uploaded", upload_url: url, job_id: doc.job_id || null,
                            job_state: "queued"});
    await del("zips", id);
    setStatus("Uploaded. Waiting for the map update...");
    if (doc.job_id) followJob(id, doc.job_id);
  }

  const following = {};
  async function followJob(id, jobId) {
    if (following[id]) return;
    following[id] = true;
    try {
      for (;;) {
        let job = null;
        try {
          const r = await fetch(location.origin + "/v1/jobs/" + encodeURIComponent(jobId),
                                {headers: authHeaders(), cache: "no-store"});
          if (r.ok) job = await r.json();
        } catch (e) {
          console.warn("job poll: network", e);
        }
        if (job) {
          const err = job.error ? (job.error.code || "") : "";
          await patchSession(id, {job_state: job.state, job_stage: job.stage || "",
                                  job_error: err, job_result: job.result || null,
                                  state: TERMINAL.includes(job.state) ? "done" : "uploaded"});
          if (TERMINAL.includes(job.state)) {
            setStatus("Job " + job.state + (err ? ": " + err : "") + ".", job.state !== "succeeded");
            return;
          }
        }
        await new Promise((res) => setTimeout(res, 1500));
      }
    } finally {
      delete following[id];
    }
  }

  async function resumeAll() {
    const all = await getAll("sessions");
    for (const s of all) {
      if (rec && s.id === rec.id) continue;
      if (s.state === "recording" && Date.now() - (s.alive_at || 0) < 3 * FLUSH_MS) {
        // written to a moment ago: another tab may still be recording it; look again soon
        scheduleRetry(3 * FLUSH_MS);
      } else if (s.state === "recording" || s.state === "stopped") {
        // a tab closed while recording (or before packing): what was stored is the bundle
        await finishSession(s.id);
      } else if (["zipped", "uploading", "waiting"].includes(s.state)
                 || (s.state === "held" && s.force)) {
        await upload(s.id);
      } else if (s.state === "needs_key" && key() && key() !== s.key_tried) {
        await upload(s.id);  // a new key was saved since the refusal
      } else if (s.state === "uploaded" && s.job_id) {
        followJob(s.id, s.job_id);
      }
    }
  }

  // ---------------------------------------------------------------- the list
  let renderQueued = false;
  function renderSessions() {
    if (renderQueued) return;
    renderQueued = true;
    setTimeout(async () => {
      renderQueued = false;
      const all = (await getAll("sessions")).sort((a, b) => (a.created < b.created ? 1 : -1));
      const ul = $("sessions");
      const kept = {};
      ul.querySelectorAll("li").forEach((li) => { kept[li.dataset.session] = li; });
      ul.textContent = "";
      for (const s of all) {
        const li = kept[s.id] || document.createElement("li");
        li.dataset.session = s.id;
        li.dataset.state = s.state;
        li.dataset.jobState = s.job_state || "";
        if (s.job_id) li.dataset.jobId = s.job_id;
        if (s.upload_url) li.dataset.uploadUrl = s.upload_url;
        let prog = li.querySelector("progress");
        li.textContent = "";
        const head = document.createElement("div");
        head.textContent = s.created.slice(0, 19).replace("T", " ") + " UTC - " +
          (s.seconds || 0).toFixed(0) + " s, " + (s.frames || 0) + " frames, " +
          ((s.zip_bytes || s.bytes || 0) / 1e6).toFixed(1) + " MB - " + s.state +
          (s.error ? " (" + s.error + ")" : "");
        const sid = document.createElement("div");
        sid.className = "sid";
        sid.textContent = s.id;
        li.append(head, sid);
        if (["zipped", "uploading", "waiting"].includes(s.state)) {
          if (!prog) prog = document.createElement("progress");
          li.append(prog);
        }
        if ((s.problems || []).length || s.state === "needs_key") {
          const why = document.createElement("div");
          why.className = "problems error";
          const codes = s.state === "needs_key" ? [(s.error || "").split(" ")[1] || "auth.invalid_key"]
            : s.problems;
          for (const code of codes) {
            const p = document.createElement("p");
            p.dataset.code = code;
            p.textContent = explain(code);
            why.append(p);
          }
          li.append(why);
        }
        if (s.state === "held") {
          const force = document.createElement("button");
          force.type = "button";
          force.className = "upload-anyway";
          force.textContent = "upload anyway";
          force.addEventListener("click", async () => {
            await patchSession(s.id, {force: true});
            await upload(s.id);
          });
          li.append(force);
        }
        if (["zipped", "uploading", "waiting", "refused", "held", "needs_key"].includes(s.state)) {
          // the bundle stays on the phone until uploaded: it can be saved as a file too
          const save = document.createElement("button");
          save.type = "button";
          save.className = "save-zip";
          save.textContent = "save zip";
          save.addEventListener("click", () => saveZip(s.id));
          li.append(save);
        }
        if (s.job_state) {
          const job = document.createElement("div");
          job.className = "job";
          const r = s.job_result;
          job.textContent = "job " + s.job_state + (s.job_stage ? " (" + s.job_stage + ")" : "") +
            (s.job_error ? ": " + s.job_error : "") +
            (r && typeof r === "object" ? " - adds " + count(r.adds) + ", deletes " +
              count(r.deletes) + ", keeps " + count(r.keeps) : "");
          li.append(job);
          if (s.job_state === "succeeded") {
            const a = document.createElement("a");
            a.className = "viewer-link";
            a.href = "/viewer?session=" + encodeURIComponent(s.id);
            a.textContent = "open in the map viewer";
            li.append(a);
          }
        }
        ul.append(li);
      }
    }, 50);
  }

  async function saveZip(id) {
    const z = await get("zips", id);
    if (!z) return;
    const a = document.createElement("a");
    a.href = URL.createObjectURL(z.blob);
    a.download = id + ".zip";
    a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  }

  function count(v) {  // the job's result holds lists (adds, deletes) and numbers (keeps)
    return Array.isArray(v) ? v.length : (typeof v === "number" ? v : 0);
  }

  function showNet() {
    $("net").dataset.online = String(navigator.onLine);
    $("net").textContent = navigator.onLine ? "online" : "offline";
  }

  // ---------------------------------------------------------------- start-up
  async function loadTexts() {
    try {
      const r = await fetch(STATIC + "/codes.json");
      if (r.ok) texts = await r.json();
    } catch (e) {
      console.warn("codes.json not loaded: codes are shown bare", e);
    }
  }

  async function init() {
    await loadTexts();
    loadSettings();
    keyFromFragment();
    showKey();
    showNet();
    $("key-save").addEventListener("click", async () => {
      const k = keyFromText($("key").value);  // the key, or the QR code's URL pasted
      $("key").value = "";
      if (await checkAndSaveKey(k)) resumeAll();
      else if (!k) showKey();
    });
    // the link opened again in a tab already showing the page
    addEventListener("hashchange", () => { if (keyFromFragment()) resumeAll(); });
    setUpScan();
    $("start").addEventListener("click", start);
    $("stop").addEventListener("click", () => stopRecording(true));
    addEventListener("online", () => { showNet(); resumeAll(); });
    addEventListener("offline", showNet);
    document.addEventListener("visibilitychange", async () => {
      // a wake lock ends when the page is hidden: take it again when it is seen again
      const r = rec;
      if (!r || document.visibilityState !== "visible" || r.locking) return;
      if (r.lock && !r.lock.released) return;
      r.locking = true;
      try {
        const lock = await wakeLock();
        if (rec === r) r.lock = lock;
        else if (lock) lock.release().catch(() => {});  // stopped meanwhile
      } finally {
        r.locking = false;
      }
    });
    if ("serviceWorker" in navigator) {
      navigator.serviceWorker.register("/collect/sw.js", {scope: "/collect"}).catch((e) =>
        console.warn("service worker not registered", e));
    }
    renderSessions();
    if (insecure()) $("start").disabled = true;
    await resumeAll();
  }

  const ready = new Promise((resolve) => {
    const go = () => init().then(resolve, (e) => { setStatus("start-up: " + e, true); resolve(); });
    if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", go);
    else go();
  });

  // for tests and the curious: the state, read-only
  self.hdmapCollect = {
    ready: ready,
    recording: () => (rec ? {id: rec.id, frames: rec.frameCount, fixes: rec.gnssCount,
                             bytes: rec.bytes, orientation: rec.browser.orientation_source} : null),
    sessions: () => getAll("sessions"),
    // the packed bundle of a recording not yet uploaded, base64 (what "save zip" saves)
    zipBase64: async (id) => {
      const z = await get("zips", id);
      if (!z) return null;
      const bytes = new Uint8Array(await z.blob.arrayBuffer());
      let text = "";
      for (let i = 0; i < bytes.length; i += 0x8000) {
        text += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
      }
      return btoa(text);
    },
    uploading: () => Object.keys(active),
    // the recording's screen wake lock (a WakeLockSentinel) while it holds one, else null
    wakeLock: () => (rec && rec.lock && !rec.lock.released ? rec.lock : null),
  };
})();
