/* hdmap map viewer (vanilla JS on Leaflet 1.9.4).
 *
 * Configuration: window.HDMAP_VIEWER_CONFIG = {
 *   mode: "standalone" | "api",
 *   title, tileUrl (null: no basemap), tileAttribution,
 *   apiBase ("/v1"), whoamiUrl ("/viewer/whoami"),
 *   data: {objects, changes, sessions}  (standalone: three GeoJSON FeatureCollections)
 * }
 * Test and scripting hooks: window.hdmapViewer (counts(), setClassFilter(), setActionFilter(),
 * setTimeRange(), select(), ready, ...).
 */
(function () {
  "use strict";

  var cfg = window.HDMAP_VIEWER_CONFIG || {};
  var MODE = cfg.mode === "api" ? "api" : "standalone";
  var API_BASE = cfg.apiBase || "/v1";
  var PROPOSALS_URL = cfg.proposalsUrl || API_BASE + "/review/proposals";
  var KEY_STORAGE = "hdmap.apiKey";
  // features per request (the API's maximum); the page URL's ?limit= lowers it (paging tests)
  var PAGE_LIMIT = Math.max(1, Math.min(10000, Math.floor(
    Number(new URLSearchParams(window.location.search).get("limit")) || cfg.pageLimit || 10000)));
  var MAX_PAGES = 1000;
  var COARSE = !!(window.matchMedia && window.matchMedia("(pointer: coarse)").matches);
  var HIT_RADIUS_PX = COARSE ? 24 : 16;

  var CLASS_COLORS = {
    pavement_marking_white_solid: "#7f7f7f",
    traffic_light_pole: "#1f77b4",
    traffic_light: "#17becf",
    pedestrian_bridge: "#8c564b",
    manhole: "#bcbd22",
    dynamic_obstacle: "#e377c2",
    hydrant: "#d62728",
    cone: "#ff7f0e",
    post: "#9467bd",
    bus_stop_sign: "#2ca02c",
    barrier: "#393b79",
    landmark: "#637939"
  };
  var SPARE_COLORS = ["#a55194", "#843c39", "#5254a3", "#8ca252", "#bd9e39", "#ad494a",
    "#6b6ecf", "#e7969c", "#7b4173", "#3182bd"];
  var ACTIONS = ["add", "delete", "move", "keep"];
  var ACTION_STYLE = {
    add: { color: "#1a9850", label: "added" },
    "delete": { color: "#d73027", label: "deleted", dashArray: "4 3" },
    move: { color: "#7b3294", label: "moved" },
    keep: { color: "#2166ac", label: "kept (seen again)" }
  };

  // ---------------------------------------------------------------- pure helpers
  function props(f) { return (f && f.properties) || {}; }
  function num(x) { return typeof x === "number" && isFinite(x) ? x : null; }
  function parseTime(s) {
    if (s === null || s === undefined || s === "") { return null; }
    var t = typeof s === "number" ? s : Date.parse(s);
    return isFinite(t) ? t : null;
  }
  function isoOf(ms) { return ms === null ? "" : new Date(ms).toISOString().replace(".000Z", "Z"); }
  function latLngOf(coord) { return [coord[1], coord[0]]; }
  function pointOf(f) {
    var g = f && f.geometry;
    if (!g || g.type !== "Point" || !Array.isArray(g.coordinates)) { return null; }
    return g.coordinates;
  }
  function lineOf(f) {
    var g = f && f.geometry;
    if (!g) { return []; }
    if (g.type === "LineString") { return g.coordinates || []; }
    if (g.type === "MultiLineString") { return [].concat.apply([], g.coordinates || []); }
    return [];
  }
  function posOf(p) {  // {lon, lat, h} | [lon, lat, h] | null -> [lon, lat, h] | null
    if (!p) { return null; }
    if (Array.isArray(p)) { return p.length >= 2 ? p : null; }
    if (num(p.lon) !== null && num(p.lat) !== null) { return [p.lon, p.lat, p.h]; }
    return null;
  }
  function haversineM(a, b) {
    var R = 6371008.8, rad = Math.PI / 180;
    var dLat = (b[1] - a[1]) * rad, dLon = (b[0] - a[0]) * rad;
    var s = Math.sin(dLat / 2) * Math.sin(dLat / 2) +
      Math.cos(a[1] * rad) * Math.cos(b[1] * rad) * Math.sin(dLon / 2) * Math.sin(dLon / 2);
    return 2 * R * Math.asin(Math.min(1, Math.sqrt(s)));
  }
  function fmtPos(p) {
    p = posOf(p);
    if (!p) { return "-"; }
    var h = num(p[2]);
    return p[1].toFixed(7) + ", " + p[0].toFixed(7) + (h === null ? "" : ", h " + h.toFixed(2) + " m");
  }
  function fmtVal(v) {
    if (v === null || v === undefined || v === "") { return "-"; }
    if (typeof v === "number") { return Number.isInteger(v) ? String(v) : v.toFixed(3); }
    return String(v);
  }

  // ---------------------------------------------------------------- state
  var state = {
    objects: [], changes: [], sessions: [],
    classOn: {}, reviewOn: {}, actionOn: { add: true, "delete": true, move: true, keep: true },
    tMin: null, tMax: null, tFrom: null, tTo: null,
    changedObjects: {}, selected: null, role: null, drawn: {}
  };
  var classColorCache = {};
  function classColor(cls) {
    if (CLASS_COLORS[cls]) { return CLASS_COLORS[cls]; }
    if (!classColorCache[cls]) {
      var h = 0, s = String(cls);
      for (var i = 0; i < s.length; i++) { h = (h * 31 + s.charCodeAt(i)) >>> 0; }
      classColorCache[cls] = SPARE_COLORS[h % SPARE_COLORS.length];
    }
    return classColorCache[cls];
  }
  function isKept(f) {
    var p = props(f);
    return p.status !== "deleted" && Array.isArray(p.seen_by) && p.seen_by.length > 0 &&
      !state.changedObjects[String(f.id)];
  }
  function inTime(t0, t1) {  // does [t0, t1] (null: open) overlap the chosen window?
    if (state.tFrom !== null && t1 !== null && t1 < state.tFrom) { return false; }
    if (state.tTo !== null && t0 !== null && t0 > state.tTo) { return false; }
    return true;
  }
  function objectVisible(f) {
    var p = props(f);
    return state.classOn[p["class"]] !== false &&
      inTime(parseTime(p.first_seen), parseTime(p.last_seen));
  }
  // Two clocks, never mixed: the drive's time (when the phone saw it: sessions' start and
  // end, observations' first and last seen) and the decision time (when the server applied
  // the revision that made a change, when a reviewer decided). The time filter is drive time;
  // a change's drive time is its evidence's first to last sighting, widened to the drive of
  // the session that made it (a delete has no sightings: that drive is when it was missed).
  function driveSpan(f) {
    var p = props(f), ev = p.evidence || {}, ts = [];
    [ev.first_seen, ev.last_seen].forEach(function (s) {
      var t = parseTime(s); if (t !== null) { ts.push(t); }
    });
    var s = p.session_id === null || p.session_id === undefined ? null :
      find("sessions", p.session_id);
    if (s) {
      [props(s).start, props(s).end].forEach(function (x) {
        var t = parseTime(x); if (t !== null) { ts.push(t); }
      });
    }
    if (!ts.length) { return [null, null]; }
    return [Math.min.apply(null, ts), Math.max.apply(null, ts)];
  }
  function changeVisible(f) {
    var p = props(f), span = driveSpan(f);
    return state.classOn[p["class"]] !== false && state.actionOn[p.action] !== false &&
      state.reviewOn[String(p.review_state)] !== false && inTime(span[0], span[1]);
  }
  function sessionVisible(f) {
    var p = props(f);
    return inTime(parseTime(p.start), parseTime(p.end));
  }

  // ---------------------------------------------------------------- DOM helpers
  function $(id) { return document.getElementById(id); }
  function el(tag, attrs, children) {
    var e = document.createElement(tag);
    Object.keys(attrs || {}).forEach(function (k) {
      if (k === "text") { e.textContent = attrs[k]; } else if (k === "onclick") {
        e.addEventListener("click", attrs[k]);
      } else { e.setAttribute(k, attrs[k]); }
    });
    (children || []).forEach(function (c) {
      e.appendChild(typeof c === "string" ? document.createTextNode(c) : c);
    });
    return e;
  }
  function setStatus(msg, isError) {
    var s = $("status");
    s.textContent = msg || "";
    s.className = isError ? "error" : "";
  }
  function table(rows) {
    return el("table", {}, rows.map(function (r) {
      var v = r[1];
      return el("tr", {}, [el("th", { text: r[0] }),
        el("td", {}, [v instanceof Node ? v : document.createTextNode(fmtVal(v))])]);
    }));
  }
  function swatchSvg(kind, color, dash) {
    var ns = "http://www.w3.org/2000/svg";
    var svg = document.createElementNS(ns, "svg");
    svg.setAttribute("class", "swatch");
    svg.setAttribute("viewBox", "0 0 14 14");
    var shape;
    if (kind === "line") {
      shape = document.createElementNS(ns, "line");
      shape.setAttribute("x1", "1"); shape.setAttribute("y1", "12");
      shape.setAttribute("x2", "13"); shape.setAttribute("y2", "2");
      shape.setAttribute("stroke-width", "2.5");
    } else {
      shape = document.createElementNS(ns, "circle");
      shape.setAttribute("cx", "7"); shape.setAttribute("cy", "7");
      shape.setAttribute("r", kind === "ring" ? "5" : "4.5");
      shape.setAttribute("stroke-width", kind === "ring" ? "2.5" : "1");
      shape.setAttribute("fill", kind === "ring" ? "none" : color);
    }
    shape.setAttribute("stroke", color);
    if (dash) { shape.setAttribute("stroke-dasharray", dash); }
    svg.appendChild(shape);
    return svg;
  }

  // ---------------------------------------------------------------- the map
  var map = L.map("map", { zoomControl: true, attributionControl: !!cfg.tileUrl,
    maxZoom: 24, zoomSnap: 0.25 });
  if (cfg.tileUrl) {
    L.tileLayer(cfg.tileUrl, { maxZoom: 24, maxNativeZoom: 19,
      attribution: cfg.tileAttribution || "" }).addTo(map);
  }
  L.control.scale({ imperial: false, maxWidth: 160 }).addTo(map);
  [["graticulePane", 350], ["sessionsPane", 410], ["keptPane", 420], ["changesPane", 430],
    ["objectsPane", 440], ["evidencePane", 450]].forEach(function (p) {
    map.createPane(p[0]).style.zIndex = String(p[1]);
  });
  var groups = {
    graticule: L.layerGroup().addTo(map),
    sessions: L.layerGroup().addTo(map),
    kept: L.layerGroup().addTo(map),
    changes: L.layerGroup().addTo(map),
    objects: L.layerGroup().addTo(map),
    evidence: L.layerGroup().addTo(map)
  };
  var sessionLines = {};  // session id -> polyline

  // Leaflet puts a string tooltip in with innerHTML: give it a text node instead
  function tip(text) { return el("span", { text: text }); }

  function tag(layer, name, id, extra) {
    layer.on("add", function () {
      var e = layer.getElement && layer.getElement();
      if (!e) { return; }
      e.setAttribute("data-layer", name);
      e.setAttribute("data-id", String(id));
      Object.keys(extra || {}).forEach(function (k) { e.setAttribute("data-" + k, extra[k]); });
    });
    return layer;
  }

  function drawGraticule() {
    groups.graticule.clearLayers();
    var b = map.getBounds();
    var span = Math.max(b.getNorth() - b.getSouth(), 1e-9);
    var steps = [1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 0.01, 0.02, 0.05, 0.1,
      0.2, 0.5, 1, 2, 5, 10, 20, 30];
    var step = steps[steps.length - 1];
    for (var i = 0; i < steps.length; i++) { if (span / steps[i] <= 8) { step = steps[i]; break; } }
    var style = { pane: "graticulePane", color: "#b9b6aa", weight: 0.7, opacity: 0.8,
      interactive: false, className: "hdmap-graticule" };
    var w = Math.max(b.getWest(), -180), e = Math.min(b.getEast(), 180);
    for (var lat = Math.ceil(b.getSouth() / step) * step; lat <= b.getNorth(); lat += step) {
      groups.graticule.addLayer(L.polyline([[lat, w], [lat, e]], style));
    }
    for (var lon = Math.ceil(w / step) * step; lon <= e; lon += step) {
      groups.graticule.addLayer(L.polyline([[b.getSouth(), lon], [b.getNorth(), lon]], style));
    }
  }

  // a Leaflet event: marks its originalEvent _stopped, so the map does not also see the click
  function stop(ev) { if (ev) { L.DomEvent.stopPropagation(ev); } }

  // Each feature's Leaflet layers are made once (makeEntries); a filter only adds or removes
  // the entries whose visibility changed (redraw), which keeps 10,000 features responsive.
  var entries = [];

  function entry(layer, f, parts, visible, extra) {
    var e = { layer: layer, f: f, parts: parts, visible: visible, shown: false };
    Object.keys(extra || {}).forEach(function (k) { e[k] = extra[k]; });
    entries.push(e);
  }

  function makeObject(f) {
    var c = pointOf(f);
    if (!c) { return; }
    var p = props(f), deleted = p.status === "deleted", color = classColor(p["class"]);
    var m = L.circleMarker(latLngOf(c), {
      pane: "objectsPane", radius: 5, color: deleted ? color : "#222", weight: deleted ? 1.5 : 1,
      fillColor: color, fillOpacity: deleted ? 0.1 : 0.95, dashArray: deleted ? "2 2" : null,
      className: "hdmap-object"
    });
    tag(m, "objects", f.id, { "class": p["class"], status: p.status || "" });
    m.bindTooltip(tip(String(p["class"]) + " " + String(f.id) + (deleted ? " (deleted)" : "")));
    m.on("click", function (ev) { stop(ev); select("objects", f.id); });
    entry("objects", f, [m], function () { return objectVisible(f); }, { cls: p["class"] });
    if (isKept(f)) {
      var k = L.circleMarker(latLngOf(c), { pane: "keptPane", radius: 8,
        color: ACTION_STYLE.keep.color, weight: 1, opacity: 0.7, fill: true, fillOpacity: 0.03,
        className: "hdmap-kept" });
      tag(k, "kept", f.id, { "class": p["class"], action: "keep" });
      k.on("click", function (ev) { stop(ev); select("objects", f.id); });
      entry("kept", f, [k], function () { return state.actionOn.keep !== false && objectVisible(f); },
        { action: "keep" });
    }
  }

  function makeChange(f) {
    var p = props(f), c = pointOf(f);
    var after = posOf(p.after), before = posOf(p.before);
    var at = c || after || before;
    if (!at) { return; }
    var st = ACTION_STYLE[p.action] || { color: "#444" };
    var pending = p.review_state === "pending", rejected = p.review_state === "rejected";
    var extra = { action: String(p.action), "class": String(p["class"]),
      "review-state": String(p.review_state) };
    var onClick = function (ev) { stop(ev); select("changes", f.id); };
    var parts = [];
    if (p.action === "move" && before && after) {
      parts.push(L.polyline([latLngOf(before), latLngOf(after)], { pane: "changesPane",
        color: st.color, weight: 2, dashArray: "5 4", className: "hdmap-change" }));
      parts.push(L.circleMarker(latLngOf(before), { pane: "changesPane", radius: 4,
        color: st.color, weight: 1.5, fill: true, fillColor: "#fff", fillOpacity: 0.8,
        className: "hdmap-change" }));
    }
    // the whole disc answers a click, and a transparent one around it widens the target
    // (a finger needs more than a 10 px ring): HIT_RADIUS_PX, larger on a touch screen
    parts.push(L.circleMarker(latLngOf(at), { pane: "changesPane", radius: HIT_RADIUS_PX,
      stroke: false, fill: true, fillColor: st.color, fillOpacity: 0, className: "hdmap-change-hit" }));
    var ring = L.circleMarker(latLngOf(at), { pane: "changesPane", radius: pending ? 11 : 10,
      color: st.color, weight: pending ? 4 : 2.5, opacity: rejected ? 0.45 : 1,
      dashArray: rejected ? "1 3" : (st.dashArray || null),
      fill: true, fillColor: st.color, fillOpacity: 0.1, className: "hdmap-change" });
    ring.bindTooltip(tip(String(p.action) + " " + String(p["class"]) + " (" +
      String(p.review_state) + ")"));
    parts.push(ring);
    parts.forEach(function (l) { tag(l, "changes", f.id, extra); l.on("click", onClick); });
    entry("changes", f, parts, function () { return changeVisible(f); }, { action: p.action });
  }

  function makeSession(f) {
    var coords = lineOf(f);
    if (coords.length < 1) { return; }
    var line = L.polyline(coords.map(latLngOf), { pane: "sessionsPane", color: "#5a5a5a",
      weight: 2, opacity: 0.7, className: "hdmap-session" });
    tag(line, "sessions", f.id, {});
    line.bindTooltip(tip("session " + String(f.id)));
    line.on("click", function (ev) { stop(ev); select("sessions", f.id); });
    sessionLines[String(f.id)] = line;
    entry("sessions", f, [line], function () { return sessionVisible(f); });
  }

  function makeEntries() {
    ["sessions", "kept", "changes", "objects"].forEach(function (k) { groups[k].clearLayers(); });
    entries = [];
    sessionLines = {};
    state.sessions.forEach(makeSession);
    state.changes.forEach(makeChange);
    state.objects.forEach(makeObject);
  }

  function redraw() {
    var d = { objects: 0, changes: 0, sessions: 0, kept: 0,
      byAction: { add: 0, "delete": 0, move: 0, keep: 0 }, byClass: {} };
    entries.forEach(function (e) {
      var v = !!e.visible();
      if (v !== e.shown) {
        var g = groups[e.layer];
        e.parts.forEach(function (l) { if (v) { g.addLayer(l); } else { g.removeLayer(l); } });
        e.shown = v;
      }
      if (!v) { return; }
      d[e.layer] += 1;
      if (e.action) { d.byAction[e.action] = (d.byAction[e.action] || 0) + 1; }
      if (e.layer === "objects") { d.byClass[e.cls] = (d.byClass[e.cls] || 0) + 1; }
    });
    state.drawn = d;
    highlightSelection();
    updateLegendCounts();
  }

  // ---------------------------------------------------------------- legend and filters
  function buildFilters() {
    var classes = {};
    state.objects.concat(state.changes).forEach(function (f) {
      var c = props(f)["class"];
      if (c !== undefined && c !== null) { classes[c] = (classes[c] || 0) + 1; }
    });
    var cf = $("class-filter");
    cf.textContent = "";
    Object.keys(classes).sort().forEach(function (cls) {
      if (state.classOn[cls] === undefined) { state.classOn[cls] = true; }
      var box = el("input", { type: "checkbox", "data-filter": "class", value: cls });
      box.checked = state.classOn[cls];
      box.addEventListener("change", function () { setClassFilter(cls, box.checked); });
      cf.appendChild(el("label", {}, [box, swatchSvg("dot", classColor(cls)), cls,
        el("span", { "class": "count", "data-count-class": cls })]));
    });
    var af = $("action-filter");
    af.textContent = "";
    ACTIONS.forEach(function (a) {
      var st = ACTION_STYLE[a];
      var box = el("input", { type: "checkbox", "data-filter": "action", value: a });
      box.checked = state.actionOn[a] !== false;
      box.addEventListener("change", function () { setActionFilter(a, box.checked); });
      af.appendChild(el("label", {}, [box, swatchSvg("ring", st.color, st.dashArray), st.label,
        el("span", { "class": "count", "data-count-action": a })]));
    });
    var reviews = {};
    state.changes.forEach(function (f) {
      var r = String(props(f).review_state);
      reviews[r] = (reviews[r] || 0) + 1;
    });
    var rf = $("review-filter");
    rf.textContent = "";
    var rkeys = Object.keys(reviews).sort();
    $("review-filter-title").hidden = rf.hidden = rkeys.length === 0;
    rkeys.forEach(function (r) {
      if (state.reviewOn[r] === undefined) { state.reviewOn[r] = true; }
      var box = el("input", { type: "checkbox", "data-filter": "review", value: r });
      box.checked = state.reviewOn[r];
      box.addEventListener("change", function () { setReviewFilter(r, box.checked); });
      rf.appendChild(el("label", {}, [box, r.replace("_", " "),
        el("span", { "class": "count", text: String(reviews[r]) })]));
    });
    var ll = $("layer-legend");
    ll.textContent = "";
    ll.appendChild(el("div", { "class": "layer-row" }, [swatchSvg("dot", "#999"), "map object",
      el("span", { "class": "count", "data-count-layer": "objects" })]));
    ll.appendChild(el("div", { "class": "layer-row" }, [swatchSvg("ring", "#999", "2 2"),
      "object marked deleted"]));
    ll.appendChild(el("div", { "class": "layer-row" }, [swatchSvg("line", "#5a5a5a"),
      "session trajectory", el("span", { "class": "count", "data-count-layer": "sessions" })]));
    ll.appendChild(el("div", { "class": "layer-row" }, [swatchSvg("line", "#ff7f00"),
      "saw the selected object"]));
    ll.appendChild(el("div", { "class": "layer-row" }, [swatchSvg("line", "#d73027", "4 3"),
      "missed the selected object"]));
    ll.appendChild(el("div", { "class": "layer-row" }, [swatchSvg("ring", "#444"),
      "change: a thick ring while its proposal is pending, dotted once rejected"]));
    buildTimeFilter();
  }

  function updateLegendCounts() {
    var d = state.drawn;
    document.querySelectorAll("[data-count-class]").forEach(function (e) {
      e.textContent = String(d.byClass[e.getAttribute("data-count-class")] || 0);
    });
    document.querySelectorAll("[data-count-action]").forEach(function (e) {
      e.textContent = String(d.byAction[e.getAttribute("data-count-action")] || 0);
    });
    document.querySelectorAll("[data-count-layer]").forEach(function (e) {
      e.textContent = String(d[e.getAttribute("data-count-layer")] || 0);
    });
  }

  function buildTimeFilter() {
    var ts = [];
    function add(s) { var t = parseTime(s); if (t !== null) { ts.push(t); } }
    state.objects.forEach(function (f) { add(props(f).first_seen); add(props(f).last_seen); });
    state.changes.forEach(function (f) {  // drive time only: not when the server applied it
      var ev = props(f).evidence || {}; add(ev.first_seen); add(ev.last_seen);
    });
    state.sessions.forEach(function (f) { add(props(f).start); add(props(f).end); });
    var box = $("time-filter");
    if (ts.length === 0) {
      state.tMin = state.tMax = state.tFrom = state.tTo = null;
      box.hidden = true;
      return;
    }
    box.hidden = false;
    state.tMin = Math.min.apply(null, ts);
    state.tMax = Math.max.apply(null, ts);
    placeSliders();  // a window chosen before a reload stays
  }
  function placeSliders() {
    var span = state.tMax - state.tMin;
    function at(t, dflt) {
      return String(t === null || !(span > 0) ? dflt :
        Math.max(0, Math.min(1000, Math.round((t - state.tMin) / span * 1000))));
    }
    $("t-from").value = at(state.tFrom, 0);
    $("t-to").value = at(state.tTo, 1000);
    showTimeLabels();
  }
  function sliderTime(v) {
    return Math.round(state.tMin + (state.tMax - state.tMin) * Number(v) / 1000);
  }
  function showTimeLabels() {
    $("t-from-label").textContent = isoOf(state.tFrom === null ? state.tMin : state.tFrom);
    $("t-to-label").textContent = isoOf(state.tTo === null ? state.tMax : state.tTo);
  }
  function onSlider() {
    var a = Number($("t-from").value), b = Number($("t-to").value);
    if (a > b) { if (this && this.id === "t-from") { b = a; $("t-to").value = String(b); } else {
      a = b; $("t-from").value = String(a); } }
    state.tFrom = a <= 0 ? null : sliderTime(a);
    state.tTo = b >= 1000 ? null : sliderTime(b);
    showTimeLabels();
    redraw();
  }
  $("t-from").addEventListener("input", onSlider);
  $("t-to").addEventListener("input", onSlider);

  function setClassFilter(cls, on) {
    state.classOn[cls] = !!on;
    var box = document.querySelector('input[data-filter="class"][value="' + CSS.escape(cls) + '"]');
    if (box) { box.checked = !!on; }
    redraw();
  }
  function setReviewFilter(r, on) {
    state.reviewOn[r] = !!on;
    var box = document.querySelector('input[data-filter="review"][value="' + CSS.escape(r) + '"]');
    if (box) { box.checked = !!on; }
    redraw();
  }
  function setActionFilter(a, on) {
    state.actionOn[a] = !!on;
    var box = document.querySelector('input[data-filter="action"][value="' + CSS.escape(a) + '"]');
    if (box) { box.checked = !!on; }
    redraw();
  }
  function setTimeRange(fromIso, toIso) {
    state.tFrom = parseTime(fromIso);
    state.tTo = parseTime(toIso);
    if (state.tMin !== null) { placeSliders(); }
    redraw();
  }

  // ---------------------------------------------------------------- selection and evidence
  function find(layer, id) {
    var list = state[layer] || [];
    for (var i = 0; i < list.length; i++) { if (String(list[i].id) === String(id)) { return list[i]; } }
    return null;
  }
  function changesOf(objectId) {
    return state.changes.filter(function (f) { return String(props(f).object_id) === String(objectId); });
  }
  function link(text, layer, id) {
    return el("a", { text: text, "data-link-layer": layer, "data-link-id": String(id),
      onclick: function () { select(layer, id); } });
  }
  function idList(ids) {
    if (!Array.isArray(ids) || ids.length === 0) { return document.createTextNode("-"); }
    return el("ul", {}, ids.map(function (s) {
      return el("li", {}, [find("sessions", s) ? link(String(s), "sessions", s) : String(s)]);
    }));
  }

  function highlightSelection() {
    Object.keys(sessionLines).forEach(function (sid) {
      sessionLines[sid].setStyle({ color: "#5a5a5a", weight: 2, opacity: 0.7, dashArray: null });
    });
    var sel = state.selected;
    if (!sel) { return; }
    var f = find(sel.layer, sel.id);
    if (!f) { return; }
    var p = props(f), seen = [], missed = [];
    if (sel.layer === "objects") { seen = p.seen_by || []; missed = p.missed_by || []; }
    if (sel.layer === "changes") {  // a delete's evidence is the sessions that missed it
      var o = find("objects", p.object_id), op = o ? props(o) : {};
      var evs = (p.evidence && p.evidence.sessions) || [];
      seen = (p.action === "delete" ? [] : evs).concat(op.seen_by || []);
      missed = (p.action === "delete" ? evs : []).concat(op.missed_by || []);
    }
    if (sel.layer === "sessions") { seen = [f.id]; }
    missed.forEach(function (s) {
      var l = sessionLines[String(s)];
      if (l) { l.setStyle({ color: "#d73027", weight: 3, opacity: 0.9, dashArray: "4 3" }); }
    });
    seen.forEach(function (s) {
      var l = sessionLines[String(s)];
      if (l) { l.setStyle({ color: "#ff7f00", weight: 4, opacity: 0.95, dashArray: null }); l.bringToFront(); }
    });
  }

  function drawEvidencePoints(center, p) {
    groups.evidence.clearLayers();
    var ev = p.evidence || {};
    var dets = p.detections || ev.detections || p.observations || ev.observations || [];
    var frames = p.frames || ev.frames || [];
    var nd = 0, nf = 0;
    (Array.isArray(frames) ? frames : []).forEach(function (q, i) {
      var c = posOf(q);
      if (!c) { return; }
      var m = L.circleMarker(latLngOf(c), { pane: "evidencePane", radius: 3, color: "#333",
        weight: 1, fill: true, fillColor: "#fff", fillOpacity: 1, className: "hdmap-evidence" });
      tag(m, "evidence", "frame-" + i, { kind: "frame" });
      groups.evidence.addLayer(m);
      nf += 1;
    });
    (Array.isArray(dets) ? dets : []).forEach(function (q, i) {
      var c = posOf(q);
      if (!c) { return; }
      if (center) {
        groups.evidence.addLayer(L.polyline([latLngOf(c), latLngOf(center)], { pane: "evidencePane",
          color: "#000", weight: 0.6, opacity: 0.5, interactive: false }));
      }
      var m = L.circleMarker(latLngOf(c), { pane: "evidencePane", radius: 2.5, color: "#000",
        weight: 1, fill: true, fillColor: "#000", fillOpacity: 0.9, className: "hdmap-evidence" });
      tag(m, "evidence", "detection-" + i, { kind: "detection" });
      groups.evidence.addLayer(m);
      nd += 1;
    });
    return { detections: nd, frames: nf };
  }

  function details(children) {
    revokeBlobs();
    var body = $("details-body");
    body.textContent = "";
    children.forEach(function (c) { body.appendChild(c); });
  }

  function showObject(f) {
    var p = props(f);
    var n = drawEvidencePoints(pointOf(f), p);
    var ch = changesOf(f.id);
    var rows = [["object", String(f.id)], ["class", p["class"]], ["status", p.status],
      ["source", p.source], ["position", fmtPos(pointOf(f))], ["first seen", p.first_seen],
      ["last seen", p.last_seen], ["support", p.support], ["misses", p.misses],
      ["revision", p.revision], ["review", p.review_state],
      ["seen by", idList(p.seen_by)], ["missed by", idList(p.missed_by)]];
    if (n.detections || n.frames) { rows.push(["evidence drawn", n.detections + " detections, " +
      n.frames + " frames"]); }
    var out = [el("div", { id: "evidence", "data-kind": "object", "data-id": String(f.id) }, [table(rows)])];
    if (ch.length) {
      out.push(el("h2", { text: "Changes" }));
      out.push(el("ul", {}, ch.map(function (c) {
        var q = props(c);
        return el("li", {}, [link(String(q.action) + " (" + String(q.review_state) + ")", "changes", c.id),
          " " + fmtVal(q.time)]);
      })));
    }
    details(out);
  }

  function showChange(f) {
    var p = props(f), ev = p.evidence || {};
    var before = posOf(p.before), after = posOf(p.after);
    var n = drawEvidencePoints(after || before, p);
    var obj = find("objects", p.object_id);
    var rows = [["change", String(f.id)], ["action", p.action],
      ["object", obj ? link(String(p.object_id), "objects", p.object_id) : p.object_id],
      ["class", p["class"]], ["before", fmtPos(before)], ["after", fmtPos(after)]];
    if (before && after) { rows.push(["moved", haversineM(before, after).toFixed(2) + " m"]); }
    rows = rows.concat([["sessions", idList(ev.sessions)], ["support", ev.support],
      ["misses", ev.misses], ["first seen", ev.first_seen], ["last seen", ev.last_seen],
      ["confidence", ev.confidence]]);
    if (obj) {  // what the object's record says now (a delete's misses are there)
      rows = rows.concat([["object seen by", idList(props(obj).seen_by)],
        ["object missed by", idList(props(obj).missed_by)]]);
    }
    var span = driveSpan(f);
    rows = rows.concat([["revision", p.revision], ["made by session", p.session_id],
      ["drive time", span[0] === null ? "-" : isoOf(span[0]) +
        (span[1] !== span[0] ? " .. " + isoOf(span[1]) : "")],
      ["decision time (server)", p.time], ["review", el("span", { "class": "state",
        id: "review-state", text: fmtVal(p.review_state) })], ["proposal", p.proposal_id]]);
    if (n.detections || n.frames) { rows.push(["evidence drawn", n.detections + " detections, " +
      n.frames + " frames"]); }
    var out = [];
    if (MODE === "api") { out.push(evidenceStrip(f)); }  // the images first
    out.push(el("div", { id: "evidence", "data-kind": "change", "data-id": String(f.id) }, [table(rows)]));
    var hasProposal = p.proposal_id !== null && p.proposal_id !== undefined;
    if (MODE === "api" && hasProposal && (state.role === "analyst" || state.role === "admin")) {
      out.push(reviewBox(f));
    }
    if (MODE === "api" && hasProposal) { out.push(reviewResult(p)); }
    if (MODE === "api") { out.push(objectHistory(p.object_id)); }
    details(out);
  }

  function showSession(f) {
    groups.evidence.clearLayers();
    var p = props(f), coords = lineOf(f);
    var seen = state.objects.filter(function (o) {
      return (props(o).seen_by || []).map(String).indexOf(String(f.id)) >= 0;
    }).length;
    details([el("div", { id: "evidence", "data-kind": "session", "data-id": String(f.id) }, [table([
      ["session", String(f.id)], ["device", p.device_id], ["start", p.start], ["end", p.end],
      ["job", p.job_id], ["job state", p.job_state], ["trajectory points", coords.length],
      ["objects it saw", seen],
      ["quarantined", p.quarantine ? p.quarantine.code + ": " + p.quarantine.message
                                   : "no"]])])]);
  }

  function select(layer, id) {
    var f = find(layer, id);
    if (!f) { return false; }
    state.selected = { layer: layer, id: String(id) };
    if (layer === "objects") { showObject(f); }
    if (layer === "changes") { showChange(f); }
    if (layer === "sessions") { showSession(f); }
    highlightSelection();
    return true;
  }
  function clearSelection() {
    state.selected = null;
    groups.evidence.clearLayers();
    highlightSelection();
    details([el("p", { "class": "hint", text: "Click an object, a change or a trajectory." })]);
  }
  map.on("click", clearSelection);

  // ---------------------------------------------------------------- the API (served mode)
  function apiKey() {
    try { return window.localStorage.getItem(KEY_STORAGE) || ""; } catch (e) { return ""; }
  }
  function authHeaders() {
    var k = apiKey();
    return k ? { Authorization: "Bearer " + k } : {};
  }
  function problemText(status, body) {
    if (body && (body.detail || body.title)) {
      return status + " " + (body.code ? body.code + ": " : "") + (body.detail || body.title);
    }
    return "HTTP " + status;
  }
  function readProblem(resp) {
    return resp.text().then(function (t) {
      var body = null;
      try { body = JSON.parse(t); } catch (e) { body = { detail: t.slice(0, 200) }; }
      var err = new Error(problemText(resp.status, body));
      err.status = resp.status;
      err.problem = body;
      throw err;
    });
  }
  function getJson(url) {
    return fetch(url, { headers: authHeaders() }).then(function (r) {
      return r.ok ? r.json() : readProblem(r);
    });
  }
  function fetchAll(collection, bbox) {
    var url = API_BASE + "/collections/" + collection + "/items?limit=" + PAGE_LIMIT +
      (bbox ? "&bbox=" + bbox.map(function (v) { return v.toFixed(7); }).join(",") : "");
    var features = [], pages = 0;
    function page(u) {
      return getJson(u).then(function (fc) {
        pages += 1;
        features = features.concat((fc && fc.features) || []);
        var next = ((fc && fc.links) || []).filter(function (l) { return l.rel === "next"; })[0];
        if (next && next.href && pages < MAX_PAGES) {
          return page(new URL(next.href, window.location.href).href);
        }
        return features;
      });
    }
    return page(url);
  }
  function bboxFromUrl() {
    var s = new URLSearchParams(window.location.search).get("bbox");
    if (!s) { return null; }
    var v = s.split(",").map(Number);
    return v.length === 4 && v.every(isFinite) ? v : null;
  }
  function extentOf(collection) {
    return getJson(API_BASE + "/collections/" + collection).then(function (c) {
      var b = c && c.extent && c.extent.spatial && c.extent.spatial.bbox && c.extent.spatial.bbox[0];
      return Array.isArray(b) && b.length >= 4 && b.every(isFinite) ?
        (b.length === 6 ? [b[0], b[1], b[3], b[4]] : b.slice(0, 4)) : null;
    }, function () { return null; });
  }
  function loadFromApi(bbox, refit) {
    setStatus("loading...");
    var chosen = bbox ? Promise.resolve(bbox) : (bboxFromUrl() ? Promise.resolve(bboxFromUrl()) :
      extentOf("objects"));
    return chosen.then(function (b) {
      return Promise.all([fetchAll("objects", b), fetchAll("changes", b), fetchAll("sessions", b)]);
    }).then(function (r) {
      setData({ objects: { features: r[0] }, changes: { features: r[1] }, sessions: { features: r[2] } },
        refit === undefined ? !bbox : refit);
      setStatus(r[0].length + " objects, " + r[1].length + " changes, " + r[2].length + " sessions");
      focusFromUrl();
    }, function (err) {
      setStatus(err.message, true);
      if (err.status === 401) { $("api-key").focus(); }
    });
  }
  // /viewer?session=ID (the collector links a finished job so): that session selected and
  // in view, once, on the first load that has it
  var focusedFromUrl = false;
  function focusFromUrl() {
    var sid = new URLSearchParams(window.location.search).get("session");
    if (focusedFromUrl || !sid) { return; }
    if (!select("sessions", sid)) {
      setStatus("session " + sid + " is not on this map (yet)", true);
      return;
    }
    focusedFromUrl = true;
    var b = L.latLngBounds(lineOf(find("sessions", sid)).map(latLngOf));
    if (b.isValid()) { map.fitBounds(b.pad(0.1), { maxZoom: 20 }); }
  }
  function whoami() {
    if (!cfg.whoamiUrl) { state.role = null; return Promise.resolve(null); }
    return getJson(cfg.whoamiUrl).then(function (me) {
      state.role = me && me.role ? String(me.role) : null;
      $("queue").hidden = !(state.role === "analyst" || state.role === "admin");
      $("whoami").textContent = "key " + String(me.key_id || "?") + ", role " + String(state.role);
      return state.role;
    }, function (err) {
      state.role = null;
      $("whoami").textContent = err.message;
      return null;
    });
  }
  // The proposal's ETag is read when its change is opened, and sent back in If-Match: if
  // someone decides it in between, the API answers 412 and the page says so.
  var lastReview = null;  // {proposal, text, state, status, error}: shown with its change

  function reviewResult(p) {
    var r = el("div", { id: "review-result", "class": "review-result" });
    if (lastReview && String(lastReview.proposal) === String(p.proposal_id)) {
      r.textContent = lastReview.text;
      if (lastReview.error) { r.className = "review-result error"; }
      if (lastReview.state) { r.setAttribute("data-state", lastReview.state); }
      if (lastReview.status) { r.setAttribute("data-status", String(lastReview.status)); }
    }
    return r;
  }
  function showReviewOutcome(p, outcome) {
    lastReview = Object.assign({ proposal: p.proposal_id }, outcome);
    var old = $("review-result");
    if (old) { old.replaceWith(reviewResult(p)); }
  }

  // The review box: Accept / Reject while the proposal is pending, Restore once it is
  // decided (the API's reopen: docs/api.md's state machine puts it back to pending, the
  // object as the engine derived it); and the review history, every decision with its time
  // and comment. The verbs the buttons offer follow the proposal's state as read from the API.
  var VERBS = { accept: "Accept", reject: "Reject", reopen: "Restore (reopen)" };
  function reviewBox(f) {
    var p = props(f), url = PROPOSALS_URL + "/" + encodeURIComponent(String(p.proposal_id));
    var comment = el("textarea", { id: "review-comment", placeholder: "comment (optional)" });
    var info = el("div", { id: "review-proposal", text: "Proposal " + String(p.proposal_id) + ": reading..." });
    var hist = el("ol", { id: "review-history", "class": "history" });
    var box = el("div", { "class": "review", "data-proposal": String(p.proposal_id) });
    var verbs = p.review_state === "pending" ? ["accept", "reject"] : ["reopen"];
    var buttons = verbs.map(function (verb) {
      var b = el("button", { type: "button", id: "review-" + (verb === "reopen" ? "restore" : verb),
        text: VERBS[verb], "data-verb": verb,
        onclick: function () { review(f, url, verb, comment.value, box.getAttribute("data-etag"), buttons); } });
      b.disabled = true;
      return b;
    });
    getJsonWithEtag(url).then(function (got) {
      var doc = got.body || {};
      var etag = got.etag || doc.etag || "";
      box.setAttribute("data-etag", etag);
      box.setAttribute("data-state", String(doc.state));
      info.textContent = "Proposal " + String(p.proposal_id) + ": " + String(doc.state) +
        (doc.version !== undefined ? " (version " + String(doc.version) + ")" : "");
      buttons.forEach(function (b) {
        var verb = b.getAttribute("data-verb");
        b.disabled = !etag || (verb === "reopen" ? doc.state === "pending" : doc.state !== "pending");
      });
      fillReviewHistory(hist, doc);
    }, function (err) {
      info.textContent = "Proposal " + String(p.proposal_id) + ": " + err.message;
      info.className = "review-result error";
    });
    box.appendChild(info);
    box.appendChild(comment);
    box.appendChild(el("div", { "class": "buttons" }, buttons));
    box.appendChild(el("h2", { text: "Review history (decision time)" }));
    box.appendChild(hist);
    return box;
  }
  function fillReviewHistory(list, doc) {
    var ds = Array.isArray(doc.decisions) ? doc.decisions : [];
    list.textContent = "";
    list.setAttribute("data-count", String(ds.length));
    if (!ds.length) {
      list.appendChild(el("li", { "class": "hint", text: "proposed " + fmtVal(doc.created) +
        "; no decision yet" }));
      return;
    }
    ds.forEach(function (d) {
      list.appendChild(el("li", { "data-action": String(d.action) }, [
        el("span", { "class": "when", text: fmtVal(d.time) }), " ",
        el("b", { text: String(d.action) }), " " + String(d.from) + " \u2192 " + String(d.to) +
        " by " + fmtVal(d.reviewer),
        d.comment ? el("div", { "class": "comment", text: String(d.comment) }) : ""]));
    });
  }

  // ---------------------------------------------------------------- evidence images
  // GET /v1/changes/{id}/evidence: the images behind a change (an add's sightings, the views
  // that missed a delete). They need the API key like every call, so each is fetched with it
  // and shown from a blob: URL; the page revokes them when the panel changes. No evidence
  // (404, or no items) is said so, and the rest of the panel stands.
  var blobUrls = [];
  function revokeBlobs() {
    blobUrls.forEach(function (u) { URL.revokeObjectURL(u); });
    blobUrls = [];
  }
  function tNsIso(t) {
    var n = typeof t === "string" ? Number(t) : t;
    return typeof n === "number" && isFinite(n) ? isoOf(Math.round(n / 1e6)) : "-";
  }
  function whyText(w) {
    if (!w || typeof w !== "object") { return ""; }
    return ["in_range", "in_view", "occluded"].filter(function (k) { return k in w; })
      .map(function (k) { return k.replace("_", " ") + (w[k] ? " yes" : " no"); }).join(", ");
  }
  function evidenceStrip(f) {
    var p = props(f);
    var title = p.action === "delete" ? "Images: the views that should have seen it" :
      "Images: the sightings";
    var strip = el("div", { id: "evidence-strip", "class": "strip", "data-state": "loading",
      text: "reading evidence..." });
    var box = el("section", { "class": "panel-part" }, [el("h2", { text: title }), strip]);
    function none(text, st) {
      strip.textContent = text;
      strip.setAttribute("data-state", st);
    }
    getJson(API_BASE + "/changes/" + encodeURIComponent(String(f.id)) + "/evidence").then(function (doc) {
      var items = (doc && Array.isArray(doc.items)) ? doc.items : [];
      if (!items.length) { none("no evidence stored for this change", "none"); return null; }
      strip.textContent = "";
      return Promise.all(items.map(function (it) {
        var img = el("img", { alt: String(it.kind) + " " + String(it.session_id),
          width: String(num(it.width) || 128), height: String(num(it.height) || 96) });
        var cap = el("figcaption", {}, [
          el("b", { text: String(it.kind).replace("_", " ") }), " ",
          find("sessions", it.session_id) ? link(String(it.session_id), "sessions", it.session_id) :
            String(it.session_id),
          el("div", { text: "drive time " + tNsIso(it.t_ns) }),
          el("div", { text: "range " + (num(it.range_m) === null ? "-" : it.range_m.toFixed(1) + " m") +
            ", confidence " + fmtVal(it.confidence) }),
          it.why ? el("div", { "class": "why", text: whyText(it.why) }) : ""]);
        var shot = el("div", { "class": "shot" }, [img]);
        var bx = Array.isArray(it.box) && it.box.length === 4 ? it.box.map(num) : null;
        var w = num(it.width), h = num(it.height);
        if (bx && bx.every(function (v) { return v !== null; }) && w && h) {
          // a keyframe's box comes as numbers in its pixels: drawn over the image
          var r = el("div", { "class": "box", "data-box": bx.join(",") });
          r.style.left = (100 * bx[0] / w) + "%";
          r.style.top = (100 * bx[1] / h) + "%";
          r.style.width = (100 * (bx[2] - bx[0]) / w) + "%";
          r.style.height = (100 * (bx[3] - bx[1]) / h) + "%";
          shot.appendChild(r);
        }
        var fig = el("figure", { "data-kind": String(it.kind), "data-session": String(it.session_id),
          "data-t-ns": String(it.t_ns) }, [shot, cap]);
        strip.appendChild(fig);
        return fetch(new URL(String(it.url), window.location.href).href, { headers: authHeaders() })
          .then(function (r) { return r.ok ? r.blob() : readProblem(r); })
          .then(function (b) {
            var u = URL.createObjectURL(b);
            blobUrls.push(u);
            return new Promise(function (res) {
              img.onload = function () { fig.setAttribute("data-loaded", "1"); res(true); };
              img.onerror = function () { fig.setAttribute("data-loaded", "0"); res(false); };
              img.src = u;
            });
          }, function (err) {
            fig.setAttribute("data-loaded", "0");
            fig.appendChild(el("div", { "class": "review-result error", text: err.message }));
            return false;
          });
      })).then(function () { strip.setAttribute("data-state", "shown"); });
    }, function (err) {
      if (err.status === 404) { none("no evidence stored for this change", "none"); return; }
      none(err.message, "error");
      strip.className = "strip review-result error";
    });
    return box;
  }

  // ---------------------------------------------------------------- the object's history
  function objectHistory(objectId) {
    var list = el("ol", { id: "object-history", "class": "history", "data-state": "loading" },
      [el("li", { "class": "hint", text: "reading..." })]);
    var now = el("div", { id: "object-now", "class": "hint" });
    var box = el("section", { "class": "panel-part" }, [
      el("h2", { text: "Object history (decision time)" }), list, now]);
    if (objectId === null || objectId === undefined) { list.textContent = "-"; return box; }
    getJson(API_BASE + "/objects/" + encodeURIComponent(String(objectId)) + "/history").then(function (doc) {
      var fs = (doc && doc.changes && Array.isArray(doc.changes.features)) ? doc.changes.features : [];
      list.textContent = "";
      fs.forEach(function (c) {
        var q = props(c);
        list.appendChild(el("li", { "data-action": String(q.action), "data-revision": String(q.revision) }, [
          el("span", { "class": "when", text: fmtVal(q.time) }), " ",
          find("changes", c.id) ? link(String(q.action), "changes", c.id) : el("b", { text: String(q.action) }),
          " revision " + fmtVal(q.revision) + ", session " + fmtVal(q.session_id) +
          (q.review_state ? ", " + String(q.review_state).replace("_", " ") : "")]));
      });
      var o = doc && doc.object ? props(doc.object) : null;
      now.textContent = o ? "now: " + fmtVal(o.status) + (o.engine_status &&
        o.engine_status !== o.status ? " (engine: " + o.engine_status + ")" : "") : "now: not on the map";
      list.setAttribute("data-state", "shown");
      list.setAttribute("data-count", String(fs.length));
    }, function (err) {
      list.textContent = err.message;
      list.setAttribute("data-state", "error");
    });
    return box;
  }
  function getJsonWithEtag(url) {
    return fetch(url, { headers: authHeaders() }).then(function (r) {
      if (!r.ok) { return readProblem(r); }
      var etag = r.headers.get("ETag");
      return r.json().then(function (body) { return { body: body, etag: etag }; });
    });
  }
  function review(f, url, verb, comment, etag, buttons) {
    var p = props(f);
    buttons.forEach(function (b) { b.disabled = true; });
    showReviewOutcome(p, { text: verb + "ing..." });
    var headers = Object.assign({ "Content-Type": "application/json" }, authHeaders());
    if (etag) { headers["If-Match"] = etag; }
    return fetch(url + "/" + verb, { method: "POST", headers: headers,
      body: JSON.stringify({ comment: comment || "" }) }).then(function (r) {
      if (!r.ok) { return readProblem(r); }
      return r.json();
    }).then(function (body) {
      var st = String((body && (body.state || body.review_state)) || "?");
      p.review_state = st;
      if (body) { queueDecided(body); }
      showReviewOutcome(p, { text: "proposal " + String(p.proposal_id) + " is now " + st, state: st });
      return loadFromApi(null, false).then(function () {
        if (state.selected) { select(state.selected.layer, state.selected.id); }
      });
    }, function (err) {
      showReviewOutcome(p, { text: err.message, error: true, status: err.status });
      buttons.forEach(function (b) { b.disabled = false; });
    });
  }

  // ---------------------------------------------------------------- the review queue
  // The pending proposals as read when the queue is opened (every page of
  // GET /v1/review/proposals?state=pending), oldest first, walked one by one. A decided
  // proposal stays in the queue with its new state (so Restore can undo it) until the queue
  // is opened again. Filters: class, action, session (the one that made the change or one
  // of its evidence sessions) and drive time; export writes the rows shown.
  var queue = { open: false, items: [], shown: [], index: -1 };
  var QUEUE_FILTERS = ["q-class", "q-action", "q-session", "q-from", "q-to"];

  function fetchProposals(st) {
    var out = [];
    function page(offset) {
      return getJson(PROPOSALS_URL + "?state=" + st + "&limit=1000&offset=" + offset).then(function (d) {
        var ps = (d && Array.isArray(d.proposals)) ? d.proposals : [];
        out = out.concat(ps);
        if (ps.length && out.length < Number(d.numberMatched) && offset / 1000 < MAX_PAGES) {
          return page(offset + ps.length);
        }
        return out;
      });
    }
    return page(0);
  }
  function queueChange(it) {  // the loaded change when it is on the map, else the proposal's
    return find("changes", it.change_id) || it.change;
  }
  function sessionsOf(change) {
    var p = props(change), s = [];
    if (p.session_id !== null && p.session_id !== undefined) { s.push(String(p.session_id)); }
    ((p.evidence && p.evidence.sessions) || []).forEach(function (x) {
      if (s.indexOf(String(x)) < 0) { s.push(String(x)); }
    });
    return s;
  }
  function utcInput(id) {  // a datetime-local input read as UTC
    var v = $(id).value;
    return v ? parseTime(v.length === 16 ? v + ":00Z" : v + "Z") : null;
  }
  function queueFilter() {
    return { cls: $("q-class").value, action: $("q-action").value,
      session: $("q-session").value, from: utcInput("q-from"), to: utcInput("q-to") };
  }
  function queueKeeps(it, q) {
    var c = queueChange(it), p = props(c);
    if (!c) { return false; }
    if (q.cls && String(p["class"]) !== q.cls) { return false; }
    if (q.action && String(p.action) !== q.action) { return false; }
    if (q.session && sessionsOf(c).indexOf(q.session) < 0) { return false; }
    var span = driveSpan(c);
    if (q.from !== null && span[1] !== null && span[1] < q.from) { return false; }
    if (q.to !== null && span[0] !== null && span[0] > q.to) { return false; }
    if ((q.from !== null || q.to !== null) && span[0] === null) { return false; }
    return true;
  }
  function fillSelect(id, values) {
    var sel = $(id), keep = sel.value;
    sel.textContent = "";
    sel.appendChild(el("option", { value: "", text: "any" }));
    values.sort().forEach(function (v) { sel.appendChild(el("option", { value: v, text: v })); });
    sel.value = values.indexOf(keep) >= 0 ? keep : "";
  }
  function buildQueueFilters() {
    var cls = {}, act = {}, ses = {};
    queue.items.forEach(function (it) {
      var c = queueChange(it), p = props(c);
      if (!c) { return; }
      cls[String(p["class"])] = 1; act[String(p.action)] = 1;
      sessionsOf(c).forEach(function (s) { ses[s] = 1; });
    });
    fillSelect("q-class", Object.keys(cls));
    fillSelect("q-action", Object.keys(act));
    fillSelect("q-session", Object.keys(ses));
  }
  function applyQueueFilter() {
    var current = queue.shown[queue.index];
    var q = queueFilter();
    queue.shown = queue.items.filter(function (it) { return queueKeeps(it, q); });
    var i = current ? queue.shown.indexOf(current) : -1;
    queue.index = i >= 0 ? i : (queue.shown.length ? 0 : -1);
    renderQueue();
    if (queue.index >= 0 && queue.shown[queue.index] !== current) { queueGo(queue.index); }
  }
  function queueRow(it) {
    var c = queueChange(it), p = props(c), span = driveSpan(c);
    var ll = pointOf(c) || posOf(p.after) || posOf(p.before) || [null, null];
    return { proposal_id: it.proposal_id, change_id: String(it.change_id), action: p.action,
      "class": p["class"], object_id: p.object_id, session_id: p.session_id,
      evidence_sessions: ((p.evidence && p.evidence.sessions) || []).join(" "),
      review_state: it.state, lon: ll[0], lat: ll[1],
      drive_start: span[0] === null ? null : isoOf(span[0]),
      drive_end: span[1] === null ? null : isoOf(span[1]),
      decision_time: p.time || null,
      confidence: p.evidence ? p.evidence.confidence : null };
  }
  var QUEUE_COLUMNS = ["proposal_id", "change_id", "action", "class", "object_id", "session_id",
    "evidence_sessions", "review_state", "lon", "lat", "drive_start", "drive_end",
    "decision_time", "confidence"];
  function renderQueue() {
    var n = queue.shown.length;
    $("queue-pos").textContent = !queue.open ? "" : (n ? (queue.index + 1) + " / " + n + " shown" : "none shown") +
      " (" + queue.items.length + " in the queue, " + queue.items.filter(function (it) {
        return it.state === "pending"; }).length + " pending)";
    $("queue-pos").setAttribute("data-index", String(queue.index));
    $("queue-pos").setAttribute("data-shown", String(n));
    $("queue-prev").disabled = !queue.open || queue.index <= 0;
    $("queue-next").disabled = !queue.open || queue.index < 0 || queue.index >= n - 1;
    $("queue-export-geojson").disabled = $("queue-export-csv").disabled = !queue.open;
    var t = $("queue-list");
    t.textContent = "";
    if (!queue.open) { return; }
    t.appendChild(el("tr", {}, ["#", "action", "class", "drive time", "state"].map(function (h) {
      return el("th", { text: h }); })));
    queue.shown.forEach(function (it, i) {
      var r = queueRow(it);
      var tr = el("tr", { "data-proposal": String(it.proposal_id), "data-change": r.change_id,
        "data-state": String(it.state), "class": i === queue.index ? "current" : "" },
        [String(it.proposal_id), String(r.action), String(r["class"]),
          r.drive_start ? r.drive_start.slice(0, 16).replace("T", " ") : "-",
          String(it.state).replace("_", " ")].map(function (v) { return el("td", { text: v }); }));
      tr.addEventListener("click", function () { queueGo(i); });
      t.appendChild(tr);
    });
  }
  function queueGo(i) {
    if (i < 0 || i >= queue.shown.length) { return false; }
    queue.index = i;
    renderQueue();
    var c = queueChange(queue.shown[i]);
    if (!c) { return false; }
    if (!select("changes", c.id)) {  // not in the loaded view: shown from the proposal
      state.selected = { layer: "changes", id: String(c.id) };
      showChange(c);
      highlightSelection();
    }
    var at = pointOf(c);
    if (at) { map.panTo(latLngOf(at)); }
    return true;
  }
  function queueMove(step) { return queue.open && queueGo(queue.index + step); }
  function openQueue() {
    $("queue-pos").textContent = "reading the pending proposals...";
    return fetchProposals("pending").then(function (ps) {
      queue.items = ps;
      queue.open = true;
      queue.index = -1;
      queue.shown = [];
      buildQueueFilters();
      applyQueueFilter();
      return queue.shown.length;
    }, function (err) {
      $("queue-pos").textContent = err.message;
      return 0;
    });
  }
  function queueDecided(doc) {  // a decision's answer: the proposal's new state in the queue
    queue.items.forEach(function (it) {
      if (String(it.proposal_id) === String(doc.proposal_id)) {
        it.state = doc.state;
        it.version = doc.version;
        if (doc.change) { it.change = doc.change; }
      }
    });
    if (queue.open) { renderQueue(); }
  }

  function download(name, type, text) {
    var u = URL.createObjectURL(new Blob([text], { type: type }));
    var a = el("a", { href: u, download: name });
    document.body.appendChild(a);
    a.click();
    a.remove();
    setTimeout(function () { URL.revokeObjectURL(u); }, 0);
  }
  function queueGeoJson() {
    return { type: "FeatureCollection", features: queue.shown.map(function (it) {
      var c = queueChange(it) || {}, r = queueRow(it);
      return { type: "Feature", id: c.id === undefined ? r.change_id : c.id,
        geometry: c.geometry || null, properties: Object.assign({}, props(c), {
          proposal_id: it.proposal_id, review_state: it.state, drive_start: r.drive_start,
          drive_end: r.drive_end, decision_time: r.decision_time }) };
    }) };
  }
  function csvCell(v) {
    if (v === null || v === undefined) { return ""; }
    var s = String(v);
    if (typeof v === "string" && /^[=+\-@\t\r]/.test(s)) { s = "'" + s; }  // no spreadsheet formulas
    return /[",\r\n]/.test(s) ? '"' + s.replace(/"/g, '""') + '"' : s;
  }
  function queueCsv() {
    return [QUEUE_COLUMNS.join(",")].concat(queue.shown.map(function (it) {
      var r = queueRow(it);
      return QUEUE_COLUMNS.map(function (k) { return csvCell(r[k]); }).join(",");
    })).join("\r\n") + "\r\n";
  }
  function setQueueFilter(name, value) {
    var e = $("q-" + name);
    if (!e) { return false; }
    e.value = value === null || value === undefined ? "" : String(value);
    applyQueueFilter();
    return true;
  }

  // the keys: a accept, r reject, u restore, n next, p previous (never while typing)
  document.addEventListener("keydown", function (ev) {
    var t = ev.target, tagName = t && t.tagName ? t.tagName.toLowerCase() : "";
    if (ev.ctrlKey || ev.metaKey || ev.altKey || tagName === "input" || tagName === "textarea" ||
        tagName === "select" || (t && t.isContentEditable)) { return; }
    var k = ev.key;
    var button = { a: "review-accept", r: "review-reject", u: "review-restore" }[k];
    if (button) {
      var b = $(button);
      if (b && !b.disabled) { ev.preventDefault(); b.click(); }
    } else if (k === "n" || k === "p") {
      if (queueMove(k === "n" ? 1 : -1)) { ev.preventDefault(); }
    }
  });

  // ---------------------------------------------------------------- data in
  function fitAll() {
    var b = L.latLngBounds([]);
    state.objects.concat(state.changes).forEach(function (f) {
      var c = pointOf(f); if (c) { b.extend(latLngOf(c)); }
    });
    state.sessions.forEach(function (f) { lineOf(f).forEach(function (c) { b.extend(latLngOf(c)); }); });
    if (b.isValid()) { map.fitBounds(b.pad(0.05), { maxZoom: 20 }); } else { map.setView([0, 0], 2); }
  }
  function setData(data, refit) {
    function feats(fc) { return (fc && Array.isArray(fc.features)) ? fc.features : []; }
    state.objects = feats(data.objects);
    state.changes = feats(data.changes);
    state.sessions = feats(data.sessions);
    state.changedObjects = {};
    state.changes.forEach(function (f) { state.changedObjects[String(props(f).object_id)] = true; });
    buildFilters();
    makeEntries();
    if (refit !== false) { fitAll(); }
    redraw();
    if (state.selected && !find(state.selected.layer, state.selected.id)) { clearSelection(); }
  }

  map.on("moveend", drawGraticule);

  var resolveReady;
  var ready = new Promise(function (r) { resolveReady = r; });
  window.hdmapViewer = {
    map: map,
    ready: ready,
    counts: function () { return JSON.parse(JSON.stringify(state.drawn)); },
    setClassFilter: setClassFilter,
    setActionFilter: setActionFilter,
    setReviewFilter: setReviewFilter,
    setTimeRange: setTimeRange,
    select: select,
    clearSelection: clearSelection,
    reload: function () { return MODE === "api" ? loadFromApi(null) : Promise.resolve(); },
    role: function () { return state.role; },
    openQueue: openQueue,
    queueNext: function () { return queueMove(1); },
    queuePrev: function () { return queueMove(-1); },
    setQueueFilter: setQueueFilter,
    queue: function () {
      return { open: queue.open, index: queue.index,
        shown: queue.shown.map(function (it) { return it.proposal_id; }),
        states: queue.shown.map(function (it) { return it.state; }),
        rows: queue.shown.map(queueRow) };
    },
    queueGeoJson: queueGeoJson,
    queueCsv: queueCsv
  };

  if (MODE === "api") {
    $("auth").hidden = false;
    $("api-key").value = apiKey();
    $("auth-form").addEventListener("submit", function (ev) {
      ev.preventDefault();
      setStatus("checking the key...");
      try { window.localStorage.setItem(KEY_STORAGE, $("api-key").value.trim()); } catch (e) {
        setStatus("cannot store the key: " + e.message, true);
      }
      whoami().then(function () { return loadFromApi(null); });
    });
    $("api-key-forget").addEventListener("click", function () {
      try { window.localStorage.removeItem(KEY_STORAGE); } catch (e) { setStatus(e.message, true); }
      $("api-key").value = "";
      state.role = null;
      $("whoami").textContent = "";
      $("queue").hidden = true;
    });
    $("queue-open").addEventListener("click", openQueue);
    $("queue-prev").addEventListener("click", function () { queueMove(-1); });
    $("queue-next").addEventListener("click", function () { queueMove(1); });
    QUEUE_FILTERS.forEach(function (id) {
      $(id).addEventListener(id === "q-from" || id === "q-to" ? "input" : "change", applyQueueFilter);
    });
    $("queue-export-geojson").addEventListener("click", function () {
      download("hdmap-review-queue.geojson", "application/geo+json",
        JSON.stringify(queueGeoJson(), null, 1));
    });
    $("queue-export-csv").addEventListener("click", function () {
      download("hdmap-review-queue.csv", "text/csv", queueCsv());
    });
    $("reload-view").addEventListener("click", function () {
      var b = map.getBounds();
      loadFromApi([b.getWest(), b.getSouth(), b.getEast(), b.getNorth()]);
    });
    setData({}, true);
    if (apiKey()) {
      whoami().then(function () { return loadFromApi(null); }).then(function () { resolveReady(true); });
    } else {
      setStatus("enter an API key to load the map");
      resolveReady(true);
    }
  } else {
    setData(cfg.data || {}, true);
    setStatus(state.objects.length + " objects, " + state.changes.length + " changes, " +
      state.sessions.length + " sessions");
    resolveReady(true);
  }
  drawGraticule();
})();
