// The Studies tab: the studies in the data folder (`flexrl study`), each shown as its
// report (the same page `flexrl report` writes: curves with CI bands, verdicts, summary
// table), rendered by the server from the store and reloaded while the study runs.
// Standalone on purpose: it needs only the tab markup in index.html and the token the
// main page keeps in sessionStorage.
(() => {
  const REFRESH_MS = 15000;
  const withToken = (path) => {
    const token = sessionStorage.getItem("flexrl-token");
    return token ? `${path}${path.includes("?") ? "&" : "?"}token=${encodeURIComponent(token)}` : path;
  };
  let studies = [];

  async function refresh(reloadFrame) {
    const section = document.getElementById("tab-studies");
    if (!section || section.hidden) return;
    const select = document.getElementById("study-select");
    const note = document.getElementById("study-note");
    const frame = document.getElementById("study-frame");
    let res;
    try {
      res = await fetch(withToken("/api/studies"));
    } catch {
      note.textContent = "the server cannot be reached";
      return;
    }
    if (!res.ok) {
      const refused = res.status === 401 || res.status === 403;
      const token = sessionStorage.getItem("flexrl-token");
      note.textContent = refused ? (token ? "token rejected" : "access token needed") : `the server answered ${res.status}`;
      return;
    }
    studies = await res.json();
    const chosen = select.value;
    select.replaceChildren(
      ...studies.map((s) => {
        const o = document.createElement("option");
        o.value = s.study_id;
        o.textContent = `${s.study_id} (${s.status})`;
        return o;
      }),
    );
    if (!studies.length) {
      note.textContent = "No study in this data folder yet: run `flexrl study fig7 --scale smoke`.";
      frame.hidden = true;
      return;
    }
    select.value = studies.some((s) => s.study_id === chosen) ? chosen : studies[0].study_id;
    const study = studies.find((s) => s.study_id === select.value);
    note.textContent = `${study.figure || ""} ${study.title || ""}: scale ${study.scale}, ${study.status}`;
    const src = withToken(`/api/studies/${encodeURIComponent(study.study_id)}/report`);
    frame.hidden = false;
    if (frame.dataset.study !== study.study_id || (reloadFrame && study.status === "running")) {
      frame.dataset.study = study.study_id;
      frame.src = src;
    }
  }

  document.addEventListener("DOMContentLoaded", () => {
    const select = document.getElementById("study-select");
    if (!select) return;
    select.addEventListener("change", () => refresh(false));
    // Refresh whenever the tab becomes visible, however it was shown: a click, or the
    // address (`?tab=studies`) on a reload or a shared link.
    const section = document.getElementById("tab-studies");
    new MutationObserver(() => {
      if (!section.hidden) refresh(false);
    }).observe(section, { attributes: true, attributeFilter: ["hidden"] });
    if (!section.hidden) refresh(false);
    setInterval(() => refresh(true), REFRESH_MS);
  });
})();
