// CoBT live view: the run page's live tree (server-sent events) and its start/stop buttons, and
// the reasons shown in place of a figure the planner could not draw. Everything from the server
// goes into the page as text (textContent), never as markup.
"use strict";

(function () {
  function text(el, value) {
    if (el) el.textContent = value === null || value === undefined ? "—" : String(value);
  }

  // A figure the planner cannot draw (the demonstration file is gone): say why instead.
  document.querySelectorAll("img[data-figure]").forEach(function (img) {
    img.addEventListener("error", function () {
      fetch(img.src).then(function (r) { return r.text(); }).then(function (why) {
        const p = document.createElement("p");
        p.className = "error";
        p.textContent = "figure not available: " + why;
        img.closest("figure").replaceWith(p);
      });
    });
  });

  const live = document.getElementById("live");
  if (!live) return;
  const robot = live.dataset.robot;
  const base = "/robots/" + encodeURIComponent(robot);
  const treeEl = document.getElementById("tree");
  const changesEl = document.getElementById("changes");
  const outcomeEl = document.getElementById("outcome");
  const errorEl = document.getElementById("run-error");
  const MAX_LOG = 300;
  let run = null;          // the run whose tree is shown
  let shape = "";          // its nodes' names and parents: a new shape rebuilds the list
  let items = [];          // li per node id
  let statuses = null;     // last status per node id (null: none seen for this run yet)
  let changes = 0;         // node-status changes seen
  let updates = 0;         // tree messages that changed at least one status

  function showError(error) {
    errorEl.hidden = false;
    errorEl.textContent = "[" + (error.code || "error") + "] " + (error.message || "");
  }

  function showOutcome(o) {
    outcomeEl.hidden = false;
    outcomeEl.className = "outcome outcome-" + (o.success ? "success" : String(o.outcome));
    outcomeEl.dataset.outcome = String(o.outcome);
    outcomeEl.textContent = "outcome: " + o.outcome + " — " + (o.reason || "") + " (" +
      o.ticks + " ticks, " + Number(o.sim_time_s).toFixed(1) + " s simulated, " +
      Number(o.wall_time_s).toFixed(1) + " s wall)";
    live.dataset.state = "finished";
  }

  function build(nodes) {
    treeEl.replaceChildren();
    items = [];
    const lists = {};
    nodes.forEach(function (n) {
      const li = document.createElement("li");
      li.dataset.node = String(n.id);
      li.dataset.type = String(n.type);
      const label = document.createElement("span");
      label.className = "node";
      label.textContent = n.name;
      const badge = document.createElement("span");
      badge.className = "badge";
      li.append(label, " ", badge);
      const parent = n.parent === null ? treeEl : lists[n.parent];
      (parent || treeEl).append(li);
      const ul = document.createElement("ul");
      li.append(ul);
      lists[n.id] = ul;
      items[n.id] = li;
    });
  }

  function logChange(t, node, from, to) {
    changes += 1;
    text(document.getElementById("change-count"), changes);
    live.dataset.changes = String(changes);
    const li = document.createElement("li");
    li.className = "to-" + to;
    li.textContent = "t=" + Number(t).toFixed(2) + " s  " + node + ": " + from + " → " + to;
    changesEl.prepend(li);
    while (changesEl.children.length > MAX_LOG) changesEl.lastElementChild.remove();
  }

  // the actions highlighted so far in this run, in order (for whoever reads the page's data)
  function seeCurrent(name) {
    const seen = live.dataset.actions ? live.dataset.actions.split("|") : [];
    if (seen[seen.length - 1] !== name) {
      seen.push(name);
      live.dataset.actions = seen.join("|");
    }
  }

  function onTree(m) {
    const nodes = m.nodes || [];
    const newShape = JSON.stringify(nodes.map(function (n) { return [n.name, n.parent]; }));
    if (m.run !== run || newShape !== shape) {
      build(nodes);
      shape = newShape;
      if (m.run !== run) statuses = null;
      run = m.run;
    }
    text(document.getElementById("run"), m.run);
    text(document.getElementById("run-skill"), m.skill);
    text(document.getElementById("ticks"), m.ticks);
    text(document.getElementById("sim-time"), Number(m.sim_time_s || 0).toFixed(2));
    const before = changes;
    const hasChild = {};
    nodes.forEach(function (n) { if (n.parent !== null) hasChild[n.parent] = true; });
    nodes.forEach(function (n) {
      const li = items[n.id];
      if (!li) return;
      li.className = "status-" + n.status;
      // the running leaf is the action being executed (or the condition being checked)
      if (n.status === "RUNNING" && !hasChild[n.id]) {
        li.classList.add("current");
        if (n.type === "Action") seeCurrent(n.name);
      }
      li.querySelector(".badge").textContent = n.status;
      if (statuses !== null) {
        const was = statuses[n.id] === undefined ? "INVALID" : statuses[n.id];
        if (was !== n.status) logChange(m.sim_time_s, n.name, was, n.status);
      }
    });
    statuses = nodes.map(function (n) { return n.status; });
    if (changes > before) {
      updates += 1;
      live.dataset.updates = String(updates);
    }
  }

  function onStatus(m) {
    text(document.getElementById("state"), m.state);
    live.dataset.state = String(m.state);
    if (m.state === "starting") {
      // a fresh tree: every node starts INVALID, so its first statuses are changes too
      run = m.run;
      statuses = [];
      shape = "";
      outcomeEl.hidden = true;
      delete outcomeEl.dataset.outcome;
      errorEl.hidden = true;
      live.dataset.actions = "";
      changes = 0;
      updates = 0;
      changesEl.replaceChildren();
      text(document.getElementById("change-count"), 0);
    }
    if (m.state === "running") text(document.getElementById("current"), m.running);
    if (m.state === "finished" && m.outcome) showOutcome(m.outcome);
  }

  const source = new EventSource(base + "/events");
  function on(name, fn) {
    source.addEventListener(name, function (e) { fn(JSON.parse(e.data)); });
  }
  on("hello", function () {
    text(document.getElementById("connection"), "live");
    live.dataset.connected = "yes";
  });
  on("status", onStatus);
  on("tree", onTree);
  on("outcome", showOutcome);
  on("run-error", showError);
  source.onerror = function () {
    text(document.getElementById("connection"), "reconnecting…");
    live.dataset.connected = "no";
  };

  function post(path, body) {
    return fetch(base + path, {
      method: "POST",
      headers: {"Content-Type": "application/json"},
      body: JSON.stringify(body || {}),
    }).then(function (r) {
      return r.json().then(function (j) {
        if (!j.ok) showError(j.error || {});
        return j;
      });
    }).catch(function (err) { showError({code: "network", message: String(err)}); });
  }

  document.getElementById("run-form").addEventListener("submit", function (e) {
    e.preventDefault();
    errorEl.hidden = true;
    post("/execute", {
      skill: document.getElementById("skill").value,
      seed: Number(document.getElementById("seed").value || 0),
    });
  });
  document.getElementById("stop").addEventListener("click", function () { post("/stop"); });
})();
