// topomap view: draws the page's data (the JSON in #topomap-data, see page.rs) as SVG and makes it explorable.
// Map coordinates are metres, y up; the world group maps them to the screen as (tx + s x, ty − s y).
"use strict";
(function () {
  const D = JSON.parse(document.getElementById("topomap-data").textContent);
  const NS = "http://www.w3.org/2000/svg";
  const NODE_RADIUS = 5; // pixels, whatever the zoom
  const $ = (id) => document.getElementById(id);
  const svg = $("svg"), world = $("world"), tip = $("tip");

  function el(tag, attrs, parent) {
    const e = document.createElementNS(NS, tag);
    for (const k in attrs) e.setAttribute(k, attrs[k]);
    if (parent) parent.appendChild(e);
    return e;
  }
  function html(tag, attrs, text) {
    const e = document.createElement(tag);
    for (const k in attrs || {}) e.setAttribute(k, attrs[k]);
    if (text !== undefined) e.textContent = text;
    return e;
  }
  const fmt = (v, d) => Number(v).toFixed(d);

  // Layers, bottom to top. Grid and rank labels live in screen space, so that text is never mirrored.
  const grid = el("g", {}, svg);
  svg.insertBefore(grid, world);
  const gRuns = el("g", {}, world), gLambda = el("g", {}, world), gEdges = el("g", {}, world);
  const gNodes = el("g", {}, world), gMarks = el("g", {}, world);
  const labels = el("g", {}, svg);

  D.runs.forEach((r, i) => {
    const pts = [];
    for (let k = 0; k + 1 < r.points.length; k += 2) pts.push(r.points[k] + "," + r.points[k + 1]);
    el("polyline", { class: "run", stroke: r.colour, points: pts.join(" "), "data-run": i }, gRuns);
  });
  D.edges.forEach(([a, b]) => {
    const [p, q] = [D.nodes[a], D.nodes[b]];
    el("line", { class: "edge", x1: p[0], y1: p[1], x2: q[0], y2: q[1], "data-edge": a + "-" + b }, gEdges);
  });
  const circles = D.nodes.map(([x, y], j) =>
    el("circle", { class: "node", cx: x, cy: y, r: 0.1, "data-node": j }, gNodes));

  // ---- view: fit, pan, zoom ----
  let s = 1, tx = 0, ty = 0, fitScale = 1;
  function bounds() {
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    const take = (x, y) => { x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); };
    D.nodes.forEach(([x, y]) => take(x, y));
    D.runs.forEach((r) => { for (let k = 0; k + 1 < r.points.length; k += 2) take(r.points[k], r.points[k + 1]); });
    if (!(x0 <= x1)) return [-1, -1, 1, 1];
    return [x0, y0, x1, y1];
  }
  function fit() {
    const [x0, y0, x1, y1] = bounds();
    const w = svg.clientWidth || 800, h = svg.clientHeight || 600;
    const dx = Math.max(x1 - x0, 1), dy = Math.max(y1 - y0, 1);
    s = fitScale = 0.9 * Math.min(w / dx, h / dy);
    tx = w / 2 - s * (x0 + x1) / 2;
    ty = h / 2 + s * (y0 + y1) / 2;
    apply();
  }
  const toScreen = (x, y) => [tx + s * x, ty - s * y];
  const toWorld = (px, py) => [(px - tx) / s, (ty - py) / s];

  function apply() {
    world.setAttribute("transform", `matrix(${s} 0 0 ${-s} ${tx} ${ty})`);
    const r = NODE_RADIUS / s;
    circles.forEach((c) => c.setAttribute("r", r));
    gMarks.querySelectorAll(".query").forEach((c) => c.setAttribute("r", 6 / s));
    drawGrid();
    drawLabels();
  }
  function niceStep(pixels) {
    const metres = pixels / s, p = Math.pow(10, Math.floor(Math.log10(metres)));
    for (const m of [1, 2, 5, 10]) if (m * p >= metres) return m * p;
    return 10 * p;
  }
  function drawGrid() {
    grid.textContent = "";
    const w = svg.clientWidth, h = svg.clientHeight, step = niceStep(90);
    const [x0, y1] = toWorld(0, 0), [x1, y0] = toWorld(w, h);
    for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
      const [px] = toScreen(x, 0);
      el("line", { class: Math.abs(x) < step / 2 ? "grid axis" : "grid", x1: px, x2: px, y1: 0, y2: h }, grid);
    }
    for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
      const [, py] = toScreen(0, y);
      el("line", { class: Math.abs(y) < step / 2 ? "grid axis" : "grid", x1: 0, x2: w, y1: py, y2: py }, grid);
    }
    $("scale-bar").style.width = step * s + "px";
    $("scale-text").textContent = (step >= 1 ? step : Number(step.toPrecision(1))) + " m";
  }
  function zoomAt(px, py, factor) {
    const next = Math.min(Math.max(s * factor, fitScale * 0.2), fitScale * 400);
    const [wx, wy] = toWorld(px, py);
    s = next;
    tx = px - s * wx;
    ty = py + s * wy;
    apply();
  }
  const local = (e) => { const b = svg.getBoundingClientRect(); return [e.clientX - b.left, e.clientY - b.top]; };
  svg.addEventListener("wheel", (e) => {
    e.preventDefault();
    const [px, py] = local(e);
    zoomAt(px, py, Math.exp(-e.deltaY * (e.deltaMode ? 0.05 : 0.0015)));
  }, { passive: false });

  const pointers = new Map();
  let moved = 0, pinch = null;
  svg.addEventListener("pointerdown", (e) => {
    pointers.set(e.pointerId, local(e));
    moved = 0;
    if (pointers.size === 2) pinch = pinchState();
    svg.classList.add("dragging");
  });
  function pinchState() {
    const [a, b] = [...pointers.values()];
    return { d: Math.hypot(a[0] - b[0], a[1] - b[1]), m: [(a[0] + b[0]) / 2, (a[1] + b[1]) / 2] };
  }
  window.addEventListener("pointermove", (e) => {
    const here = local(e);
    const [wx, wy] = toWorld(here[0], here[1]);
    if (here[0] >= 0 && here[1] >= 0 && here[0] <= svg.clientWidth && here[1] <= svg.clientHeight)
      $("cursor").textContent = `x ${fmt(wx, 2)} m, y ${fmt(wy, 2)} m`;
    if (!pointers.has(e.pointerId)) return;
    const last = pointers.get(e.pointerId);
    pointers.set(e.pointerId, here);
    if (pointers.size === 1) {
      tx += here[0] - last[0];
      ty += here[1] - last[1];
      moved += Math.abs(here[0] - last[0]) + Math.abs(here[1] - last[1]);
      apply();
    } else if (pointers.size === 2 && pinch) {
      const now = pinchState();
      tx += now.m[0] - pinch.m[0];
      ty += now.m[1] - pinch.m[1];
      if (pinch.d > 0) zoomAt(now.m[0], now.m[1], now.d / pinch.d);
      moved += 10;
      pinch = now;
      apply();
    }
  });
  const release = (e) => {
    pointers.delete(e.pointerId);
    pinch = pointers.size === 2 ? pinchState() : null;
    if (pointers.size === 0) svg.classList.remove("dragging");
  };
  window.addEventListener("pointerup", release);
  window.addEventListener("pointercancel", release);
  window.addEventListener("resize", fit);
  $("reset").addEventListener("click", fit);

  // ---- colours and legend ----
  const modes = [];
  if (D.places) modes.push(["place", "predicted place"]);
  if (D.truth) modes.push(["label", "true " + D.label]);
  modes.push(["none", "none"]);
  const select = $("colour-by");
  modes.forEach(([v, t]) => select.appendChild(html("option", { value: v }, t)));
  function classOf(j) {
    if (select.value === "place") return D.places.predicted[j];
    if (select.value === "label") return D.truth[j];
    return null;
  }
  function recolour() {
    circles.forEach((c, j) => {
      const k = classOf(j);
      c.setAttribute("fill", k === null ? (select.value === "none" ? "#555" : "#fff") : D.colours[k]);
    });
    legend();
  }
  select.addEventListener("change", recolour);

  function legend() {
    const box = $("legend");
    box.textContent = "";
    if (D.runs.length) {
      box.appendChild(html("h2", {}, "Runs"));
      D.runs.forEach((r) => {
        const row = html("div", { class: "key" });
        const line = html("span", { class: "line" });
        line.style.borderColor = r.colour;
        row.append(line, html("span", {}, r.name));
        box.appendChild(row);
      });
    }
    if (select.value === "none") return;
    const counts = new Map();
    let unknown = 0;
    D.nodes.forEach((_, j) => {
      const k = classOf(j);
      if (k === null) unknown++; else counts.set(k, (counts.get(k) || 0) + 1);
    });
    box.appendChild(html("h2", {}, select.value === "place" ? "Predicted place" : "True " + D.label));
    [...counts.keys()].sort((a, b) => a - b).forEach((k) => {
      const row = html("div", { class: "key", "data-class": D.classes[k] });
      const dot = html("span", { class: "swatch" });
      dot.style.background = D.colours[k];
      row.append(dot, html("span", {}, D.classes[k]), html("span", { class: "count" }, counts.get(k) + " nodes"));
      box.appendChild(row);
    });
    if (unknown) {
      const row = html("div", { class: "key" });
      row.append(html("span", { class: "swatch" }), html("span", {}, "won no labelled frame"), html("span", { class: "count" }, unknown + " nodes"));
      box.appendChild(row);
    }
  }

  // ---- screen-space labels: ranks of found and localized nodes ----
  let foundNodes = [], topNodes = [];
  function drawLabels() {
    labels.textContent = "";
    const put = (list, dy) => list.forEach((j, i) => {
      const [px, py] = toScreen(D.nodes[j][0], D.nodes[j][1]);
      const t = el("text", { class: "rank", x: px + 7, y: py + dy }, labels);
      t.textContent = i + 1;
    });
    put(foundNodes, -6);
    put(topNodes, 12);
  }

  // ---- hover and the node panel ----
  const neighbours = D.nodes.map(() => []);
  D.edges.forEach(([a, b]) => { neighbours[a].push(b); neighbours[b].push(a); });
  gNodes.addEventListener("pointerover", (e) => {
    const j = e.target.getAttribute("data-node");
    if (j === null) return;
    tip.textContent = "node " + j;
    tip.hidden = false;
    const [px, py] = local(e);
    tip.style.left = px + 10 + "px";
    tip.style.top = py - 24 + "px";
  });
  gNodes.addEventListener("pointerout", () => { tip.hidden = true; });
  gNodes.addEventListener("click", (e) => {
    const j = e.target.getAttribute("data-node");
    if (j !== null && moved < 4) select_node(Number(j));
  });

  function nodeLink(j) {
    const a = html("a", { class: "node-link", "data-goto": j }, String(j));
    a.addEventListener("click", () => select_node(j));
    return a;
  }
  function bars(rows) {
    const box = html("div");
    rows.forEach(([name, p, colour]) => {
      const bar = html("div", { class: "bar" });
      const fill = html("span");
      fill.style.width = 100 * p + "%";
      fill.style.background = colour || "#c9d8ef";
      bar.append(fill, html("em", {}, `${name} ${fmt(p, 3)}`));
      box.appendChild(bar);
    });
    return box;
  }
  let selected = null;
  function select_node(j) {
    if (selected !== null) circles[selected].classList.remove("selected");
    selected = j;
    circles[j].classList.add("selected");
    const panel = $("panel");
    panel.textContent = "";
    panel.appendChild(html("h2", { "data-field": "id" }, "Node " + j));
    const table = html("table", { class: "facts" });
    const row = (label, field, content) => {
      const tr = html("tr"), td = html("td", { "data-field": field });
      if (typeof content === "string") td.textContent = content; else td.appendChild(content);
      tr.append(html("th", {}, label), td);
      table.appendChild(tr);
    };
    const [x, y] = D.nodes[j];
    row("position", "position", `${fmt(x, 2)}, ${fmt(y, 2)} m`);
    if (D.frames) row("frames won", "frames", String(D.frames[j]));
    if (D.truth) {
      const k = D.truth[j];
      const total = D.counts[j].reduce((n, c) => n + c[1], 0);
      const mine = D.counts[j].find((c) => c[0] === k);
      row("true " + D.label, "truth", k === null ? "—" : `${D.classes[k]} (${mine[1]} of ${total} frames)`);
    }
    if (D.places) {
      const k = D.places.predicted[j];
      const p = Math.max(...D.places.probabilities[j]);
      row("predicted place", "predicted", `${D.classes[k]} (${fmt(p, 3)})`);
    }
    const links = html("span");
    neighbours[j].sort((a, b) => a - b).forEach((n, i) => {
      if (i) links.append(", ");
      links.appendChild(nodeLink(n));
    });
    row("neighbours", "neighbours", links);
    panel.appendChild(table);
    if (D.places) {
      panel.appendChild(html("h2", {}, "Place probabilities"));
      const rows = D.places.classes.map((k, i) => [D.classes[k], D.places.probabilities[j][i], D.colours[k]]);
      rows.sort((a, b) => b[1] - a[1]);
      panel.appendChild(bars(rows));
    }
    if (D.objects) {
      panel.appendChild(html("h2", {}, "Objects (the network's classifier on c_j)"));
      const box = bars(D.objects.top[j].map(([k, p]) => [D.objects.names[k], p]));
      box.setAttribute("data-field", "objects");
      panel.appendChild(box);
    }
    if (D.thumbs && D.thumbs[j].length) {
      panel.appendChild(html("h2", {}, "Frames it won"));
      const box = html("div", { class: "thumbs", "data-field": "thumbs" });
      D.thumbs[j].forEach((uri) => box.appendChild(html("img", { src: uri, alt: "a frame node " + j + " won" })));
      panel.appendChild(box);
    }
  }
  function panelHint() {
    const panel = $("panel");
    panel.textContent = "";
    panel.appendChild(html("h2", {}, "Node"));
    panel.appendChild(html("p", { class: "hint" }, "Click a node to see what it holds. Drag to pan, scroll or pinch to zoom."));
  }

  // ---- class search: the nodes `topomap find` ranks first ----
  const search = $("search");
  const norm = (t) => t.trim().toLowerCase().replace(/_/g, " ");
  const byName = new Map();
  if (D.objects) {
    const list = $("classes");
    D.objects.names.forEach((n, k) => {
      byName.set(norm(n), k);
      list.appendChild(html("option", { value: n }));
    });
  } else {
    search.disabled = true;
    search.placeholder = "objects need --weights";
  }
  function find() {
    circles.forEach((c) => { c.classList.remove("found"); c.removeAttribute("data-rank"); });
    const box = $("found");
    box.textContent = "";
    foundNodes = [];
    const text = norm(search.value);
    search.classList.remove("bad");
    if (!text) { box.hidden = true; drawLabels(); return; }
    box.hidden = false;
    const k = byName.get(text);
    if (k === undefined) {
      search.classList.add("bad");
      const near = D.objects.names.filter((n) => norm(n).includes(text)).slice(0, 5);
      box.appendChild(html("h2", {}, "Find"));
      box.appendChild(html("p", { class: "hint" }, near.length ? "ImageNet classes like it: " + near.join(", ") : "no ImageNet class by that name"));
      drawLabels();
      return;
    }
    const ranked = D.objects.find[k];
    foundNodes = ranked.map(([j]) => j);
    ranked.forEach(([j], i) => { circles[j].classList.add("found"); circles[j].setAttribute("data-rank", i + 1); });
    box.appendChild(html("h2", {}, `Nodes ranked by P(${D.objects.names[k]})`));
    const ol = html("ol", { class: "list", id: "found-list" });
    ranked.forEach(([j, p]) => {
      const li = html("li", { "data-node-rank": j });
      li.append(nodeLink(j), ` — ${fmt(p, 4)}`);
      ol.appendChild(li);
    });
    box.appendChild(ol);
    drawLabels();
  }
  search.addEventListener("input", find);

  // ---- localized frames ----
  function queries() {
    if (!D.queries) return;
    const box = $("queries");
    box.hidden = false;
    box.appendChild(html("h2", {}, `Localized frames (${D.queries.length})`));
    const ul = html("ul", { id: "query-list", tabindex: 0 });
    D.queries.forEach((q, i) => ul.appendChild(html("li", { "data-query": i, title: q.name }, q.name)));
    box.appendChild(ul);
    const detail = html("div", { id: "query-detail" });
    box.appendChild(detail);
    let chosen = null;
    const choose = (i) => {
      if (chosen !== null) ul.children[chosen].classList.remove("chosen");
      chosen = i;
      ul.children[i].classList.add("chosen");
      ul.children[i].scrollIntoView({ block: "nearest" });
      const q = D.queries[i];
      circles.forEach((c) => c.classList.remove("top"));
      gMarks.textContent = "";
      gLambda.textContent = "";
      el("circle", { class: "lambda", cx: q.position[0], cy: q.position[1], r: D.lambda }, gLambda);
      el("circle", { class: "query", cx: q.position[0], cy: q.position[1], r: 6 / s }, gMarks);
      topNodes = q.top.map(([j]) => j);
      topNodes.forEach((j) => circles[j].classList.add("top"));
      detail.textContent = "";
      detail.appendChild(html("p", {}, `${q.name}, taken at ${fmt(q.position[0], 2)}, ${fmt(q.position[1], 2)} m (dashed: within λ = ${D.lambda} m)`));
      const ol = html("ol", { class: "list" });
      q.top.forEach(([j, a]) => {
        const li = html("li", { "data-top": j });
        li.append(nodeLink(j), ` — activation ${a}`);
        if (q.truth.includes(j)) li.appendChild(html("span", { class: "hit" }, " ✓ within λ"));
        ol.appendChild(li);
      });
      detail.appendChild(ol);
      drawLabels();
    };
    ul.addEventListener("click", (e) => {
      const i = e.target.getAttribute("data-query");
      if (i !== null) choose(Number(i));
    });
    ul.addEventListener("keydown", (e) => {
      const step = { ArrowDown: 1, ArrowUp: -1 }[e.key];
      if (!step) return;
      e.preventDefault();
      choose(Math.min(Math.max((chosen === null ? -1 : chosen) + step, 0), D.queries.length - 1));
    });
  }

  $("stats").textContent = `${D.nodes.length} nodes, ${D.edges.length} edges` +
    (D.runs.length ? `, ${D.runs.length} run${D.runs.length > 1 ? "s" : ""}` : "") + `, λ = ${D.lambda} m`;
  recolour();
  panelHint();
  queries();
  fit();
  document.body.setAttribute("data-ready", Math.round(performance.now()));
})();
