// mpc-track situation display: what lies under and around the formation — the water (shores,
// islands, no-go zones and the line the plans keep inside, as the server's shapely made them, in
// the run's ENU metres), every tag heard (the followed one highlighted), the mission's phase, and
// the operator's choice of the tag to follow. Loaded before app.js; its functions are called by
// app.js's frame, so they may use app.js's globals (S, toScreen, control…).
"use strict";

const LAND = "#e6e1d3", WATER = "#d6e9f6", NO_GO = "rgba(198, 40, 40, 0.18)", TAG_OTHER = "#6a4c93";

// --- the water ------------------------------------------------------------------------------------
function ringPath(g, ring) {
  ring.forEach((p, i) => { const [x, y] = toScreen(p); i ? g.lineTo(x, y) : g.moveTo(x, y); });
  g.closePath();
}

// One path of a polygon's rings, filled even-odd: its holes (islands) stay land.
function polygonPath(g, rings) {
  g.beginPath();
  for (const ring of rings) ringPath(g, ring);
}

function drawWater(g, W, H) {
  const water = S.water;
  S.drawn.water = 0;
  if (!water) return;
  g.fillStyle = LAND; g.fillRect(0, 0, W, H);
  for (const rings of water.area) {
    polygonPath(g, rings); g.fillStyle = WATER; g.fill("evenodd");
    g.strokeStyle = "#5b6b4e"; g.lineWidth = 1.4; g.stroke();
    S.drawn.water += rings.length;
  }
  for (const rings of water.no_go) {
    polygonPath(g, rings); g.fillStyle = NO_GO; g.fill("evenodd");
    g.strokeStyle = "#c62828"; g.lineWidth = 1; g.setLineDash([6, 3]); g.stroke(); g.setLineDash([]);
    S.drawn.water += rings.length;
  }
  if (water.margin_m > 0) {  // the keep line: every plan stays inside it
    g.strokeStyle = "#4a6b8a"; g.lineWidth = 0.8; g.setLineDash([3, 4]);
    for (const rings of water.keep) { polygonPath(g, rings); g.stroke(); S.drawn.water += rings.length; }
    g.setLineDash([]);
  }
}

// --- the tags --------------------------------------------------------------------------------------
// Every tag at the cursor's sample: the followed one's estimate is the sample's, the others' are
// in its other_tags; the true positions come from the truth rows when the fleet logged them.
function tagsAt(c) {
  const s = c.sample;
  if (!s) return [];
  const out = [];
  if (s.followed !== undefined && s.followed !== null) out.push({ id: s.followed, estimate: s.estimate, followed: true });
  for (const [id, estimate] of Object.entries(s.other_tags || {})) out.push({ id: +id, estimate, followed: false });
  const truth = c.truth && c.truth.tags_enu_m;
  for (const t of out) t.truth = truth ? truth[String(t.id)] || null : null;
  return out.sort((a, b) => a.id - b.id);
}

// Every tag heard up to the cursor, for the follow control's choices.
function tagsHeard(c) {
  const heard = new Set();
  for (let i = 0; i <= c.iSample; i++) {
    const s = S.samples[i];
    if (s.followed !== undefined && s.followed !== null) heard.add(s.followed);
    for (const id of Object.keys(s.other_tags || {})) heard.add(+id);
  }
  if (S.telemetry && S.telemetry.tags) for (const id of S.telemetry.tags) heard.add(id);
  return [...heard].sort((a, b) => a - b);
}

function drawTags(g, c) {
  const tags = tagsAt(c);
  S.drawn.tags = [];
  g.font = "11px system-ui, sans-serif";
  for (const t of tags) {
    if (t.truth && !t.followed) star(g, toScreen(t.truth), 5, "#777");
    const p = t.estimate && t.estimate.position;
    if (!p || !p.every(Number.isFinite)) continue;
    const [x, y] = toScreen(p);
    if (!t.followed) {  // the followed one is app.js's estimate (track, ellipse, dot)
      if (t.estimate.covariance && t.estimate.valid) ellipse(g, p, t.estimate.covariance, TAG_OTHER);
      g.fillStyle = t.estimate.valid ? TAG_OTHER : "#aaa";
      g.beginPath(); g.moveTo(x, y - 6); g.lineTo(x + 6, y); g.lineTo(x, y + 6); g.lineTo(x - 6, y); g.closePath(); g.fill();
    } else {
      g.strokeStyle = "#c2185b"; g.lineWidth = 2; g.beginPath(); g.arc(x, y, 9, 0, 2 * Math.PI); g.stroke();
    }
    g.fillStyle = t.followed ? "#c2185b" : TAG_OTHER;
    g.font = t.followed ? "bold 12px system-ui, sans-serif" : "11px system-ui, sans-serif";
    g.fillText(t.followed ? `tag ${t.id} · followed` : `tag ${t.id}`, x + 10, y + 14);
    S.drawn.tags.push({ id: t.id, followed: t.followed, x, y });
  }
}

// --- the side panel: tags, the follow control, the phase ----------------------------------------------
function setupFollow() {
  const steer = S.mode === "live" && S.canControl;
  document.getElementById("follow-tag").disabled = !steer;
  document.getElementById("set-follow").disabled = !steer;
  document.getElementById("set-follow").hidden = !steer;
  S.followChoices = "";
}

function updateTags(c) {
  const tags = tagsAt(c), heard = tagsHeard(c);
  document.getElementById("tags").hidden = !heard.length;
  if (!heard.length) return;
  const body = document.querySelector("#tag-table tbody");
  body.innerHTML = tags.map((t) => {
    const e = t.estimate, P = e && e.covariance;
    const where = e && e.position && e.position.every(Number.isFinite) ? `${e.position[0].toFixed(1)}, ${e.position[1].toFixed(1)}` : "–";
    const sigma = P && e.valid ? Math.sqrt(P[0][0] + P[1][1]).toFixed(2) : "–";
    return `<tr data-tag="${t.id}" class="${t.followed ? "followed" : ""}"><td>${t.followed ? "★ " : ""}${t.id}</td>` +
           `<td>${where}</td><td>${sigma}</td><td>${e && e.valid ? "valid" : "no track"}</td></tr>`;
  }).join("");
  const chosen = c.operator.overrides.follow;
  const select = document.getElementById("follow-tag");
  const key = heard.join(",");
  if (S.followChoices !== key) {  // rebuilt only when a tag is first heard: an open list stays open
    select.innerHTML = `<option value="">policy (auto)</option>` + heard.map((id) => `<option value="${id}">tag ${id}</option>`).join("");
    S.followChoices = key;
    if (S.followPick !== undefined) select.value = S.followPick;
  }
  // the operator's pick stands until it is sent (the samples would put the current choice back
  // in the list between the pick and the click on "follow": a click would then send that)
  if (document.activeElement !== select && S.followPick === undefined) {
    select.value = chosen === undefined || chosen === null ? "" : String(chosen);
  }
  const followed = tags.find((t) => t.followed);
  setText("followed", followed ? `following tag ${followed.id}` + (chosen === undefined || chosen === null
    ? " (the configured policy)" : " (the operator's choice)") : "no tag followed yet");
}

function updatePhase(c) {
  const phase = c.sample && c.sample.phase;
  const badge = document.getElementById("phase");
  badge.hidden = !phase;
  if (phase) setText("phase", phase, `phase ${phase}`);
}

// Whether a tracker event of sample r is its phase transition's own line ("search → contact: …").
function isPhaseText(r, text) {
  return Boolean(r.transition) && text.startsWith(`${r.transition.from} → ${r.transition.to}`);
}

// The mission's phase changes, for the events list (none when the run log has no phases).
function phaseEvents(t) {
  const out = [];
  for (const r of S.samples) {
    if (r.t_s > t) break;
    const tr = r.transition;
    if (!tr) continue;
    const detail = tr.detail && typeof tr.detail === "object" ? Object.entries(tr.detail).map(([k, v]) => `${k} ${v}`).join(", ") : tr.detail;
    out.push({ t: tr.t_s === undefined ? r.t_s : tr.t_s, kind: "phase",
               text: `phase ${tr.from} → ${tr.to}` + (tr.reason ? `: ${tr.reason}` : "") + (detail ? ` (${detail})` : "") });
  }
  return out;
}

document.getElementById("follow-tag").addEventListener("change", (e) => { S.followPick = e.target.value; });
document.getElementById("set-follow").addEventListener("click", async () => {
  const v = document.getElementById("follow-tag").value;
  await control({ action: "follow", value: v === "" ? null : +v });
  S.followPick = undefined;
});
