// flexrl dashboard. Talks only to /api (DESIGN). Config fields, their defaults and
// descriptions come from /api/config/schema, task entries and units from /api/tasks,
// curriculum tables from /api/presets and /api/runs, stream event names from
// /api/events/kinds: nothing here re-declares them. ES modules, no build step.

import { api } from "./api.js";
import { checkpoints, refreshCheckpoints } from "./checkpoints.js";
import { wireCompare } from "./compare.js";
import { wireCoupling } from "./coupling.js";
import { wireCurves } from "./curves.js";
import { $ } from "./dom.js";
import { buildForm } from "./launch.js";
import "./maze.js"; // draws when its tab is shown ("tab-shown" on bus.js)
import "./search.js"; // curriculum searches: studies.js wires them into the Studies tab
import { wireRollout } from "./rollouts.js";
import { pollRuns, wireImport } from "./runs.js";
import { wireRunTable } from "./runtable.js";
import { catalog, dash, session } from "./state.js";
import { wireSurfaces } from "./surfaces.js";
import { showTab, wireTabs } from "./tabs.js";
import { fromUrl, readUrlState } from "./url.js";
import "./viewer.js"; // loads when its tab is shown

async function init() {
  const params = new URLSearchParams(location.search);
  if (params.get("token")) {
    sessionStorage.setItem("flexrl-token", params.get("token"));
    params.delete("token"); // keep the token out of the address bar (the rest is view state)
    history.replaceState(null, "", location.pathname + (params.size ? `?${params}` : ""));
  }
  readUrlState();
  session.token = sessionStorage.getItem("flexrl-token");
  $("#auth-save").addEventListener("click", () => {
    session.token = $("#auth-token").value.trim();
    sessionStorage.setItem("flexrl-token", session.token);
    location.reload();
  });
  wireTabs(); // clicks, arrow keys, aria-controls
  $("#new-run").addEventListener("click", () => showTab("launch"));
  wireImport(); // the Runs panel's policy upload (issue 38 §3)
  wireRunTable(); // filter, tags and notes, the ticked runs' differences and export (issue 41 §3)
  wireCurves();
  wireRollout();
  wireSurfaces();
  wireCoupling(); // coupling index and critic calibration, in the surfaces tab (issue 21)
  wireCompare(); // rollout comparison, in the Rollout tab (issue 13.8)
  showTab(fromUrl.tab || "launch");
  try {
    const [schema, tasks, presets, kinds] = await Promise.all([
      api("/api/config/schema"), api("/api/tasks"), api("/api/presets"), api("/api/events/kinds"),
    ]);
    catalog.schema = schema;
    catalog.kinds = kinds.kinds;
    catalog.streamEnd = kinds.end;
    catalog.tasks = Object.fromEntries(tasks.map((t) => [t.spec.name, t]));
    catalog.presets = presets;
    buildForm();
  } catch (err) {
    $("#launch-status").textContent = `could not load the form: ${err.message}`;
  }
  await pollRuns();
  setInterval(pollRuns, 1500);
  setInterval(() => { if (checkpoints.stale && (dash.tab === "rollout" || dash.tab === "surfaces")) refreshCheckpoints(); }, 3000);
}

document.addEventListener("DOMContentLoaded", init);
