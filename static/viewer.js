// photonstore viewer: plain JavaScript against the HTTP API (no build step).
"use strict";
const $ = (id) => document.getElementById(id);
let bundled = [];
let current = null;       // selected scene id
let cam = null;           // {target:[x,y,z], dist, yaw, pitch, fov}
let lastVersion = -1;
let dragging = false;
let stillTimer = null;

async function api(path, opts) {
  const r = await fetch(path, opts);
  const t = await r.text();
  let body = null;
  try { body = t ? JSON.parse(t) : null; } catch (_) { body = t; }
  if (!r.ok) throw new Error((body && body.error && body.error.message) || r.statusText);
  return body;
}

function camFromQuery(q) {
  const p = new URLSearchParams(q);
  const v = (k, d) => (p.get(k) || d).split(",").map(Number);
  const eye = v("eye", "0,0,-3"), look = v("look", "0,0,0");
  const d = [eye[0] - look[0], eye[1] - look[1], eye[2] - look[2]];
  const dist = Math.hypot(d[0], d[1], d[2]) || 1;
  return { target: look, dist, yaw: Math.atan2(d[0], d[2]), pitch: Math.asin(d[1] / dist),
           fov: Number(p.get("fov") || 40) };
}

function eyeOf(c) {
  const cp = Math.cos(c.pitch);
  return [c.target[0] + c.dist * cp * Math.sin(c.yaw), c.target[1] + c.dist * Math.sin(c.pitch),
          c.target[2] + c.dist * cp * Math.cos(c.yaw)];
}

function imageUrl(size, spp, format) {
  const e = eyeOf(cam).map((x) => x.toFixed(4)).join(",");
  const l = cam.target.map((x) => x.toFixed(4)).join(",");
  return `/scenes/${current}/image?eye=${e}&look=${l}&fov=${cam.fov}&width=${size}&height=${size}` +
         `&spp=${spp}&format=${format}&view=${$("view").value}`;
}

function show(quick) {
  if (!current || !cam || lastVersion < 1) return;
  $("view-img").src = quick ? imageUrl(128, 1, "png") : imageUrl(512, 4, "png");
  $("dl-png").href = imageUrl(512, 16, "png");
  $("dl-exr").href = imageUrl(512, 16, "exr");
}

function moved() {
  show(true);
  clearTimeout(stillTimer);
  stillTimer = setTimeout(() => show(false), 250);
}

async function refreshList() {
  const s = await api("/scenes");
  const sel = $("scenes");
  const keep = current;
  sel.innerHTML = "";
  for (const sc of s.scenes) {
    const o = document.createElement("option");
    o.value = sc.id;
    o.textContent = `${sc.name} (${sc.status}, v${sc.version})`;
    sel.appendChild(o);
  }
  if (keep) sel.value = keep;
}

async function poll() {
  if (current) {
    try {
      const s = await api(`/scenes/${current}`);
      const p = s.progress;
      $("status").textContent = `${s.name}: ${s.status}${s.reason ? " (" + s.reason + ")" : ""}\n` +
        `version ${s.version}, ${s.photons} photons` +
        (p ? `\n${p.phase} ${(100 * p.fraction).toFixed(0)}%` + (p.eta_s != null ? `, ETA ${p.eta_s.toFixed(1)} s` : "") : "");
      $("progress").value = p ? p.fraction : (s.status === "ready" ? 1 : 0);
      $("lights").innerHTML = "";
      for (const l of s.lights) {
        const div = document.createElement("div");
        div.textContent = `${l.name}: scale `;
        const inp = document.createElement("input");
        inp.type = "number"; inp.step = "0.1"; inp.min = "0"; inp.value = l.scale; inp.style.width = "5em";
        inp.onchange = () => api(`/scenes/${current}/lights/${encodeURIComponent(l.name)}`,
          { method: "PATCH", headers: { "Content-Type": "application/json" },
            body: JSON.stringify({ scale: Number(inp.value) }) }).catch((e) => alert(e.message));
        div.appendChild(inp);
        $("lights").appendChild(div);
      }
      if (s.version !== lastVersion) {
        lastVersion = s.version;
        show(false);
        drawCurve();
      }
    } catch (e) {
      $("status").textContent = e.message;
    }
  }
  setTimeout(poll, 700);
}

async function drawCurve() {
  const c = $("curve"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  let data;
  try { data = await api(`/scenes/${current}/convergence`); } catch (_) { return; }
  const pts = data.versions.filter((v) => v.error_estimate != null);
  if (pts.length === 0) {
    $("curve-note").textContent = `${data.versions.length} version(s); no error estimate reported yet`;
    return;
  }
  $("curve-note").textContent = "";
  const tx = Math.max(...pts.map((p) => p.seconds)) || 1, ty = Math.max(...pts.map((p) => p.error_estimate)) || 1;
  g.strokeStyle = "#8cf"; g.beginPath();
  pts.forEach((p, i) => {
    const x = 10 + (c.width - 20) * p.seconds / tx, y = c.height - 10 - (c.height - 20) * p.error_estimate / ty;
    if (i === 0) g.moveTo(x, y); else g.lineTo(x, y);
  });
  g.stroke();
}

function select(id, camQuery) {
  current = id;
  lastVersion = -1;
  const sc = bundled.find((b) => b.name === (camQuery || ""));
  cam = camFromQuery(camQuery || (sc && sc.camera) || "eye=278,273,-800&look=278,273,0&fov=39.3");
}

async function submit(body, type, name) {
  const photons = $("photons").value;
  const r = await api(`/scenes?photons=${photons}&name=${encodeURIComponent(name)}`,
    { method: "POST", headers: type ? { "Content-Type": type } : {}, body });
  return r.id;
}

async function init() {
  api("/healthz").then(() => { $("health").textContent = "service ok"; })
    .catch(() => { $("health").textContent = "service down"; });
  bundled = (await api("/bundled")).scenes;
  for (const b of bundled) {
    const o = document.createElement("option");
    o.value = b.name; o.textContent = b.name;
    $("bundled").appendChild(o);
  }
  $("submit-bundled").onclick = async () => {
    const b = bundled.find((x) => x.name === $("bundled").value);
    const text = await (await fetch(b.url)).text();
    try {
      const id = await submit(text, b.content_type, b.name);
      select(id, b.camera);
      refreshList();
    } catch (e) { alert(e.message); }
  };
  $("submit-upload").onclick = async () => {
    const files = $("files").files;
    if (!files.length) return;
    const fd = new FormData();
    for (let i = 0; i < files.length; i++) {
      fd.append(i === 0 ? "main" : (files[i].webkitRelativePath || files[i].name), files[i], files[i].name);
    }
    try {
      const id = await submit(fd, null, files[0].name);
      select(id, null);
      refreshList();
    } catch (e) { alert(e.message); }
  };
  $("scenes").onchange = () => select($("scenes").value, null);
  $("refine").onclick = () => current && api(`/scenes/${current}/photons`,
    { method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ count: Number($("photons").value) }) }).catch((e) => alert(e.message));
  $("delete").onclick = async () => {
    if (!current) return;
    await api(`/scenes/${current}`, { method: "DELETE" }).catch((e) => alert(e.message));
    current = null; refreshList();
  };
  $("view").onchange = () => show(false);
  const img = $("view-img");
  let last = null;
  img.addEventListener("mousedown", (e) => { dragging = true; last = [e.clientX, e.clientY, e.shiftKey]; e.preventDefault(); });
  window.addEventListener("mouseup", () => { dragging = false; });
  window.addEventListener("mousemove", (e) => {
    if (!dragging || !cam) return;
    const dx = e.clientX - last[0], dy = e.clientY - last[1];
    last = [e.clientX, e.clientY, e.shiftKey];
    if (e.shiftKey) {
      const s = cam.dist * 0.002;
      const right = [Math.cos(cam.yaw), 0, -Math.sin(cam.yaw)];
      cam.target = cam.target.map((t, i) => t - right[i] * dx * s);
      cam.target[1] += dy * s;
    } else {
      cam.yaw -= dx * 0.01;
      cam.pitch = Math.max(-1.5, Math.min(1.5, cam.pitch + dy * 0.01));
    }
    moved();
  });
  img.addEventListener("wheel", (e) => { if (!cam) return; e.preventDefault(); cam.dist *= Math.exp(e.deltaY * 0.001); moved(); });
  refreshList();
  poll();
}
init();
