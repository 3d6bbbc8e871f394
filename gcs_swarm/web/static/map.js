// gcs-swarm web view: the map (Leaflet 1.9.4, vendored in leaflet/; no CDN).
// The scene's `map` (gcs_swarm/web/mapscene.py) gives the mission NED frame's WGS-84 origin and
// the tiles: a URL template, or the ground station's own tiles/{z}/{x}/{y} from a local MBTiles /
// PMTiles file; without tiles a scaled grid with latitude / longitude labels is drawn.
// Mission NED [m] is placed about the origin on its tangent plane with the WGS-84 radii of
// curvature there (meridional M, prime vertical N): under 1 cm from pymap3d's over 1 km.
"use strict";

window.GeoMap = (() => {
  const A = 6378137.0, E2 = 6.69437999014e-3, DEG = 180 / Math.PI;
  const COLOURS = ["#ffffff", "#4e9af1", "#f28e2b", "#59a14f", "#e15759", "#b07aa1", "#76b7b2",
    "#edc948", "#ff9da7", "#9c755f", "#8cd17d", "#a0cbe8", "#f1ce63", "#d37295", "#86bcb6"];
  const box = () => document.getElementById("map");
  let map = null, origin = null, rm = 1, rn = 1, key = null, statics = null, grid = null, tiles = null;
  let marks = [], renderer = null, fitted = false, user = false;

  function setOrigin(o) {
    origin = o;
    const s = Math.sin(o[0] / DEG), w = 1 - E2 * s * s;
    rm = A * (1 - E2) / Math.pow(w, 1.5);
    rn = A / Math.sqrt(w) * Math.cos(o[0] / DEG);
  }
  const ll = (n, e) => [origin[0] + n / rm * DEG, origin[1] + e / rn * DEG];

  function niceStep(span) {
    const raw = span / 6, p = Math.pow(10, Math.floor(Math.log10(raw)));
    for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
    return 10 * p;
  }

  function drawGrid() {  // the graticule of the view: lines and their lat / lon labels
    if (!grid) return;
    grid.clearLayers();
    const b = map.getBounds(), step = niceStep(Math.max(b.getNorth() - b.getSouth(), 1e-6));
    const stepLon = niceStep(Math.max(b.getEast() - b.getWest(), 1e-6));
    const dec = (s) => Math.max(0, Math.ceil(-Math.log10(s)));
    let count = 0;
    for (let lat = Math.ceil(b.getSouth() / step) * step; lat <= b.getNorth() && count < 40; lat += step, count++) {
      L.polyline([[lat, b.getWest()], [lat, b.getEast()]], { color: "#3a4658", weight: 1, interactive: false }).addTo(grid);
      L.marker([lat, b.getWest()], { interactive: false, icon: L.divIcon({ className: "gridlabel", html: `${lat.toFixed(dec(step))}°`, iconAnchor: [-4, 14] }) }).addTo(grid);
    }
    for (let lon = Math.ceil(b.getWest() / stepLon) * stepLon; lon <= b.getEast() && count < 80; lon += stepLon, count++) {
      L.polyline([[b.getSouth(), lon], [b.getNorth(), lon]], { color: "#3a4658", weight: 1, interactive: false }).addTo(grid);
      L.marker([b.getSouth(), lon], { interactive: false, icon: L.divIcon({ className: "gridlabel", html: `${lon.toFixed(dec(stepLon))}°`, iconAnchor: [-4, 16] }) }).addTo(grid);
    }
    box().dataset.gridLines = String(count);
  }

  function fencePolygons(f) {  // a few plausible shapes of a mission's geofence, drawn as given
    const out = [];
    const pts = (o) => o.polygon_latlon_deg || o.points_latlon_deg || o.latlon_deg
      || (o.polygon_ne_m || o.points_ne_m || o.polygon_ned_m || []).map((p) => ll(p[0], p[1]));
    const walk = (o, exclude) => {
      if (!o) return;
      if (Array.isArray(o)) { o.forEach((x) => walk(x, exclude)); return; }
      if (typeof o !== "object") return;
      const p = pts(o);
      if (p && p.length >= 3) out.push({ p, exclude: exclude || o.type === "exclusion" || o.kind === "exclusion" });
      for (const k of ["inclusion", "polygons", "zones", "items"]) if (o[k]) walk(o[k], exclude);
      if (o.exclusion) walk(o.exclusion, true);
    };
    walk(f, false);
    return out;
  }

  function drawStatics(sc) {
    statics.clearLayers();
    const route = (sc.route || []).map((p) => ll(p[0], p[1]));
    if (route.length) L.polyline(route, { color: "#7b8594", weight: 2, dashArray: "6 4", interactive: false }).addTo(statics);
    for (const o of sc.obstacles || []) {
      const c = ll(o.center_ned_m[0], o.center_ned_m[1]);
      L.circle(c, { radius: o.radius_m, color: "#e0605e", weight: 2, fillOpacity: 0.35, interactive: false }).addTo(statics);
      if (o.safety_distance_m) L.circle(c, { radius: o.radius_m + o.safety_distance_m, color: "#e0605e", weight: 1, dashArray: "4 4", fill: false, interactive: false }).addTo(statics);
    }
    const fences = fencePolygons(sc.geofence);
    for (const f of fences) L.polygon(f.p, { color: f.exclude ? "#e5b454" : "#6cc070", weight: 2, fill: !!f.exclude, fillOpacity: 0.15, interactive: false }).addTo(statics);
    box().dataset.fence = String(fences.length);
    box().dataset.obstacles = String((sc.obstacles || []).length);
    return route;
  }

  function scene(sc) {
    const m = sc && sc.map;
    if (!m || !m.origin || typeof L === "undefined") { document.body.dataset.map = "off"; return; }
    document.body.dataset.map = "on";
    if (!map) {
      map = L.map(box(), { zoomSnap: 1, attributionControl: true });  // whole zooms: tiles unscaled, no seams
      renderer = L.canvas({ padding: 0.2 });
      statics = L.layerGroup().addTo(map);
      L.control.scale({ imperial: false }).addTo(map);
      map.on("dragstart", () => { user = true; });
      box().addEventListener("wheel", () => { user = true; }, { passive: true });
      map.on("dblclick", () => { user = false; fitted = false; });
      map.on("moveend", drawGrid);
    }
    map.invalidateSize();
    const k = JSON.stringify([m.origin, m.tiles, sc.n]);
    setOrigin(m.origin);
    const route = drawStatics(sc);
    if (k === key) return;
    key = k;
    if (tiles) { tiles.remove(); tiles = null; }
    if (grid) { grid.remove(); grid = null; }
    const b = box();
    b.dataset.tilesLoaded = "0"; b.dataset.tileErrors = "0";
    if (m.tiles) {
      b.dataset.kind = "tiles";
      tiles = L.tileLayer(m.tiles.url, { minZoom: 0, maxZoom: 22, minNativeZoom: m.tiles.min_zoom, maxNativeZoom: m.tiles.max_zoom, attribution: m.tiles.attribution || m.tiles.source || "" }).addTo(map);
      tiles.on("tileload", () => { b.dataset.tilesLoaded = String(Number(b.dataset.tilesLoaded) + 1); });
      tiles.on("tileerror", () => { b.dataset.tileErrors = String(Number(b.dataset.tileErrors) + 1); });
    } else {
      b.dataset.kind = "grid";
      grid = L.layerGroup().addTo(map);
    }
    marks.forEach((c) => c.remove());
    marks = [];
    for (let i = 0; i < sc.n; i++) {
      const lead = sc.role && sc.role[i] === "leader";
      marks.push(L.circleMarker(ll(0, 0), { renderer, radius: lead ? 6 : 4, color: "#10141a", weight: 1, fillColor: COLOURS[(sc.group[i] || 0) % COLOURS.length], fillOpacity: 1 }));
    }
    fitted = false; user = false;
    const pts = route.length ? route : [ll(0, 0)];
    map.fitBounds(L.latLngBounds(pts).pad(0.15), { maxZoom: 19 });
    drawGrid();
  }

  function frame(f) {
    if (!map || !origin || !f || !f.pos) return;
    const n = Math.min(f.n, marks.length), pos = f.pos;
    let shown = 0, sn = 0, se = 0;
    for (let i = 0; i < n; i++) {
      const N = pos[3 * i], E = pos[3 * i + 1], c = marks[i];
      if (!isFinite(N) || !isFinite(E)) { if (c._map) c.remove(); continue; }
      c.setLatLng(ll(N, E));
      const op = f.state && f.state[i] !== 0 ? 0.35 : 1;  // not flying: faded
      if (c.options.fillOpacity !== op) c.setStyle({ fillOpacity: op });
      if (!c._map) c.addTo(map);
      shown++; sn += N; se += E;
    }
    const b = box();
    b.dataset.markers = String(shown);
    if (shown && n) b.dataset.leader = JSON.stringify(ll(pos[0], pos[1]).map((x) => Number(x.toFixed(7))));
    if (shown && !user) {  // follow the swarm until the operator pans or zooms (double-click: follow again)
      const c = L.latLng(ll(sn / shown, se / shown));
      if (!fitted || !map.getBounds().pad(-0.3).contains(c)) { map.panTo(c, { animate: false }); fitted = true; }
    }
  }

  return { scene, frame, ll: (n, e) => (origin ? ll(n, e) : null), get map() { return map; } };
})();
