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
  function changeVisible(f) {
    var p = props(f);
    var t = parseTime(p.time);
    return state.classOn[p["class"]] !== false && state.actionOn[p.action] !== false &&
      state.reviewOn[String(p.review_state)] !== false && inTime(t, t);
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
    state.changes.forEach(function (f) { add(props(f).time); });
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
    rows = rows.concat([["revision", p.revision], ["made by session", p.session_id],
      ["applied", p.time], ["review", el("span", { "class": "state", id: "review-state",
        text: fmtVal(p.review_state) })], ["proposal", p.proposal_id]]);
    if (n.detections || n.frames) { rows.push(["evidence drawn", n.detections + " detections, " +
      n.frames + " frames"]); }
    var out = [el("div", { id: "evidence", "data-kind": "change", "data-id": String(f.id) }, [table(rows)])];
    if (canReview(p)) { out.push(reviewBox(f)); }
    if (MODE === "api" && p.proposal_id !== null && p.proposal_id !== undefined) {
      out.push(reviewResult(p));
    }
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
    }, function (err) {
      setStatus(err.message, true);
      if (err.status === 401) { $("api-key").focus(); }
    });
  }
  function whoami() {
    if (!cfg.whoamiUrl) { state.role = null; return Promise.resolve(null); }
    return getJson(cfg.whoamiUrl).then(function (me) {
      state.role = me && me.role ? String(me.role) : null;
      $("whoami").textContent = "key " + String(me.key_id || "?") + ", role " + String(state.role);
      return state.role;
    }, function (err) {
      state.role = null;
      $("whoami").textContent = err.message;
      return null;
    });
  }
  function canReview(p) {
    return MODE === "api" && p.proposal_id !== null && p.proposal_id !== undefined &&
      p.review_state === "pending" && (state.role === "analyst" || state.role === "admin");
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

  function reviewBox(f) {
    var p = props(f), url = PROPOSALS_URL + "/" + encodeURIComponent(String(p.proposal_id));
    var comment = el("textarea", { id: "review-comment", placeholder: "comment (optional)" });
    var info = el("div", { id: "review-proposal", text: "Proposal " + String(p.proposal_id) + ": reading..." });
    var box = el("div", { "class": "review", "data-proposal": String(p.proposal_id) });
    var buttons = ["accept", "reject"].map(function (verb) {
      var b = el("button", { type: "button", id: "review-" + verb,
        text: verb === "accept" ? "Accept" : "Reject",
        onclick: function () { review(f, url, verb, comment.value, box.getAttribute("data-etag"), buttons); } });
      b.disabled = true;
      return b;
    });
    getJsonWithEtag(url).then(function (got) {
      var doc = got.body || {};
      var etag = got.etag || doc.etag || "";
      box.setAttribute("data-etag", etag);
      info.textContent = "Proposal " + String(p.proposal_id) + ": " + String(doc.state) +
        (doc.version !== undefined ? " (version " + String(doc.version) + ")" : "");
      buttons.forEach(function (b) { b.disabled = !etag || doc.state !== "pending"; });
    }, function (err) {
      info.textContent = "Proposal " + String(p.proposal_id) + ": " + err.message;
      info.className = "review-result error";
    });
    box.appendChild(info);
    box.appendChild(comment);
    box.appendChild(el("div", { "class": "buttons" }, buttons));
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
      showReviewOutcome(p, { text: "proposal " + String(p.proposal_id) + " is now " + st, state: st });
      return loadFromApi(null, false).then(function () {
        if (state.selected) { select(state.selected.layer, state.selected.id); }
      });
    }, function (err) {
      showReviewOutcome(p, { text: err.message, error: true, status: err.status });
      buttons.forEach(function (b) { b.disabled = false; });
    });
  }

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
    role: function () { return state.role; }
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
