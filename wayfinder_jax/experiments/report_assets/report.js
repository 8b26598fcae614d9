// The page of `wayfinder report`: plain JavaScript, no libraries, nothing from the network.
// data/index.js calls WF.index(run) with the header, the tables and each map's episode
// list; an episode's chunk file (data/episodes_<map>_<k>.js), inserted when one of its
// episodes is opened, calls WF.chunk(map, k, episodes). Text from the run always goes in
// as textContent, never as HTML. The URL's hash names the map and the open episode
// (#map=<slug>&episode=<position in the map's list>), so a view can be linked to.
"use strict";

const WF = (() => {
  const PAGE_SIZE = 50;
  const MARGIN_M = 10; // the picture shows the episode's extent plus this, inside its region
  const SVG_NS = "http://www.w3.org/2000/svg";
  const chunks = new Map(); // "<slug>/<k>" -> {promise, resolve, reject}
  const view = {map: null, outcome: "all", bucket: "all", queries: "any", page: 0, episode: null};
  let run = null;

  function el(tag, props = {}, ...children) {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(props)) {
      if (key === "text") node.textContent = value;
      else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
      else node.setAttribute(key, value);
    }
    for (const child of children) if (child != null) node.append(child);
    return node;
  }

  function svg(tag, attrs = {}, ...children) {
    const node = document.createElementNS(SVG_NS, tag);
    for (const [key, value] of Object.entries(attrs)) node.setAttribute(key, value);
    for (const child of children) if (child != null) node.append(child);
    return node;
  }

  const number = (n) => n.toLocaleString("en-US");
  const percent = (k, n) => (n ? `${(100 * k / n).toFixed(2)}%` : "-");
  const seconds = (s) => (s == null ? "-" : s < 1 ? `${(1000 * s).toFixed(1)} ms` : `${s.toFixed(2)} s`);
  const point = (p) => `(${p.join(", ")})`;
  const count = (name, value) => el("span", {"data-count": name, text: number(value)});
  const plural = (n, one, many = `${one}s`) => (n === 1 ? one : many);

  // ---------------------------------------------------------------- header and tables

  function flatten(value, prefix, rows) {
    if (value && typeof value === "object" && !Array.isArray(value)) {
      for (const [key, inner] of Object.entries(value)) flatten(inner, prefix ? `${prefix}.${key}` : key, rows);
    } else {
      rows.push([prefix, typeof value === "string" ? value : JSON.stringify(value)]);
    }
    return rows;
  }

  function table(columns, rows, className) {
    return el("div", {class: "scroll"}, el("table", {class: className || ""},
      el("thead", {}, el("tr", {}, ...columns.map((c) => el("th", {text: c})))),
      el("tbody", {}, ...rows.map((r) => el("tr", {}, ...r.map((c) => el("td", {text: c})))))));
  }

  function header() {
    const c = run.counts;
    const images = run.state_maps === null
      ? el("p", {class: "note", text: "This run kept no state maps (it was made before they " +
          "were saved): its queries show their prompts and answers without images."})
      : null;
    const parts = [
      el("h1", {text: `WayFinder run: ${run.label || "(no label)"}`}),
      el("p", {class: "where", text: `${run.run} (report built ${run.built})`}),
      el("p", {class: "counts"}, count("episodes", c.episodes), plural(c.episodes, " episode"),
        ", ", count("successes", c.successes), ` reached the goal (${percent(c.successes, c.episodes)}), `,
        count("queries", c.queries), plural(c.queries, " query", " queries"), " to the high level, ",
        count("maps", c.maps), plural(c.maps, " map")),
      images,
      el("details", {class: "config"}, el("summary", {text: "configuration (config.json)"}),
        table(["setting", "value"], flatten(run.config, "", []), "fields")),
    ];
    document.getElementById("run").replaceChildren(...parts.filter((part) => part !== null));
    document.title = `WayFinder report: ${run.label || run.run}`;
  }

  function tables() {
    document.getElementById("tables").replaceChildren(el("h2", {text: "Tables"}),
      ...run.tables.map((t) => el("div", {class: "result"}, el("h3", {text: t.title}),
        t.note ? el("p", {class: "note", text: t.note}) : null, table(t.columns, t.rows, "results"))));
  }

  // ---------------------------------------------------------------- maps and the list

  function maps() {
    const root = document.getElementById("maps");
    if (!run.maps.length) {
      root.replaceChildren(el("h2", {text: "Episodes"}), el("p", {text: "This run holds no episodes."}));
      return;
    }
    root.replaceChildren(el("h2", {text: "Episodes"}),
      el("nav", {class: "tabs"}, ...run.maps.map((m) => el("button", {
        type: "button", "data-map": m.slug, onclick: () => go(m.slug, null)}, `${m.name} (${number(m.episodes)})`))),
      el("div", {id: "map"}));
  }

  function filters(map) {
    const list = map.list;
    const n = list.index.length;
    const howMany = (keep) => list.index.reduce((k, _, i) => k + (keep(i) ? 1 : 0), 0);
    const select = (key, label, options) => el("label", {}, `${label} `, el("select", {
      id: `filter-${key}`,
      onchange: (event) => { view[key] = event.target.value; view.page = 0; renderList(); },
    }, ...options.map(([value, text]) => el("option", {value}, text))));
    const withQueries = howMany((i) => list.queries[i] > 0);
    return el("div", {class: "filters"},
      select("outcome", "outcome", [["all", `all (${number(n)})`], ...run.outcomes.map(
        (o) => [o, `${o} (${number(howMany((i) => list.tags[i].includes(o)))})`])]),
      select("bucket", "optimal actions", [["all", "all"], ...run.buckets.map(
        (b) => [b, `${b} (${number(howMany((i) => list.bucket[i] === b))})`])]),
      select("queries", "queries", [["any", "any"], ["with", `with queries (${number(withQueries)})`],
        ["without", `without (${number(n - withQueries)})`]]));
  }

  function showMap(map) {
    Object.assign(view, {map, outcome: "all", bucket: "all", queries: "any", page: 0, episode: null});
    const panel = document.getElementById("map");
    panel.dataset.map = map.slug;
    panel.replaceChildren(
      el("p", {class: "counts"}, el("strong", {text: map.name}), ": ", count("episodes", map.episodes),
        plural(map.episodes, " episode"), ", ", count("successes", map.successes),
        ` reached (${percent(map.successes, map.episodes)}), `, count("queries", map.queries),
        plural(map.queries, " query", " queries")),
      filters(map),
      el("div", {class: "browse"},
        el("div", {class: "listing"}, el("p", {id: "matching"}), el("table", {id: "list"}), el("div", {id: "pager"})),
        el("div", {id: "episode", "data-state": "none"},
          el("p", {class: "hint", text: "Open an episode from the list."}))));
    for (const button of document.querySelectorAll(".tabs button")) {
      button.classList.toggle("active", button.dataset.map === map.slug);
    }
    renderList();
  }

  function matching(list) {
    const rows = [];
    for (let i = 0; i < list.index.length; i++) {
      if (view.outcome !== "all" && !list.tags[i].includes(view.outcome)) continue;
      if (view.bucket !== "all" && list.bucket[i] !== view.bucket) continue;
      if (view.queries === "with" && !list.queries[i]) continue;
      if (view.queries === "without" && list.queries[i]) continue;
      rows.push(i);
    }
    return rows;
  }

  function lowLevel(success) {
    return success === null ? "not flown" : success ? "reached" : "failed";
  }

  function renderList() {
    const map = view.map;
    const list = map.list;
    const rows = matching(list);
    const pages = Math.max(1, Math.ceil(rows.length / PAGE_SIZE));
    view.page = Math.min(view.page, pages - 1);
    const shown = rows.slice(view.page * PAGE_SIZE, (view.page + 1) * PAGE_SIZE);
    document.getElementById("matching").replaceChildren(count("matching", rows.length),
      ` of ${number(list.index.length)} episodes match`);
    document.getElementById("list").replaceChildren(
      el("thead", {}, el("tr", {}, ...["index", "path", "optimal", "steps", "outcome", "low level", "queries"]
        .map((c) => el("th", {text: c})))),
      el("tbody", {}, ...shown.map((i) => el("tr", {
        "data-position": i, class: i === view.episode ? "open" : "", onclick: () => go(map.slug, i)},
      el("td", {text: list.index[i]}), el("td", {class: "path", text: list.path[i]}),
      el("td", {text: list.optimal[i]}), el("td", {text: list.steps[i]}),
      el("td", {class: list.tags[i][0], text: list.tags[i].join(", ")}),
      el("td", {text: lowLevel(list.low_level_success[i])}), el("td", {text: list.queries[i]})))));
    const turn = (delta) => () => { view.page += delta; renderList(); };
    document.getElementById("pager").replaceChildren(
      el("button", {type: "button", id: "previous", onclick: turn(-1)}, "previous"),
      el("span", {text: ` page ${view.page + 1} of ${pages} `}),
      el("button", {type: "button", id: "next", onclick: turn(1)}, "next"));
    document.getElementById("previous").disabled = view.page === 0;
    document.getElementById("next").disabled = view.page >= pages - 1;
    if (!performance.getEntriesByName("wf-list-rendered").length) performance.mark("wf-list-rendered");
  }

  // ---------------------------------------------------------------- routing and chunks

  function go(slug, position) {
    location.hash = position === null ? `map=${slug}` : `map=${slug}&episode=${position}`;
  }

  function route() {
    const params = new URLSearchParams(location.hash.slice(1));
    const map = run.maps.find((m) => m.slug === params.get("map")) || run.maps[0];
    if (!map) return;
    if (view.map !== map) showMap(map);
    const position = params.has("episode") ? Number(params.get("episode")) : null;
    for (const row of document.querySelectorAll("#list tr[data-position]")) {
      row.classList.toggle("open", Number(row.dataset.position) === position);
    }
    if (position !== view.episode) openEpisode(map, position);
  }

  function loadChunk(map, k) {
    const key = `${map.slug}/${k}`;
    if (!chunks.has(key)) {
      const entry = {};
      entry.promise = new Promise((resolve, reject) => Object.assign(entry, {resolve, reject}));
      chunks.set(key, entry);
      const src = map.chunks[k];
      document.head.append(el("script", {src, onerror: () => {
        chunks.delete(key);
        entry.reject(new Error(`${src} could not be loaded: rebuild the report with \`wayfinder report RUN\``));
      }}));
    }
    return chunks.get(key).promise;
  }

  async function openEpisode(map, position) {
    view.episode = position;
    const panel = document.getElementById("episode");
    if (position === null || !(position >= 0 && position < map.episodes)) {
      panel.dataset.state = "none";
      panel.replaceChildren(el("p", {class: "hint", text: "Open an episode from the list."}));
      return;
    }
    panel.dataset.state = "loading";
    panel.replaceChildren(el("p", {class: "hint", text: "Loading the episode..."}));
    const k = Math.floor(position / map.chunk_episodes);
    try {
      const episodes = await loadChunk(map, k);
      if (view.map !== map || view.episode !== position) return; // another one was opened since
      panel.replaceChildren(...episode(map, episodes[position - k * map.chunk_episodes]));
      panel.dataset.state = "ready";
      panel.dataset.position = position;
      performance.mark("wf-episode-rendered");
    } catch (err) {
      panel.dataset.state = "error";
      panel.replaceChildren(el("p", {class: "error", text: err.message}));
    }
  }

  // ---------------------------------------------------------------- one episode

  function picture(map, ep) {
    const {region, image, note} = map.regions[ep.region];
    const [x0, y0, x1, y1] = region;
    const width = x1 - x0 + 1, height = y1 - y0 + 1;
    const u = (x) => x - x0 + 0.5, v = (y) => y1 - y + 0.5;
    const spots = [ep.start, ep.goal, ...ep.trajectory, ...ep.queries.filter((q) => q.waypoint).map((q) => q.waypoint)];
    const us = spots.map((p) => u(p[0])), vs = spots.map((p) => v(p[1]));
    const left = Math.max(0, Math.min(...us) - MARGIN_M), right = Math.min(width, Math.max(...us) + MARGIN_M);
    const top = Math.max(0, Math.min(...vs) - MARGIN_M), bottom = Math.min(height, Math.max(...vs) + MARGIN_M);
    const side = Math.max(right - left, bottom - top); // a square view, centred on the extent
    const box = [(left + right - side) / 2, (top + bottom - side) / 2, side, side];
    const r = Math.max(0.5, side / 50);
    const title = (text) => svg("title", {}, text);
    const at = ([x, y]) => [u(x), v(y)];
    const diamond = ([a, b]) => `${a},${b - r} ${a + r},${b} ${a},${b + r} ${a - r},${b}`;
    const triangle = ([a, b]) => `${a},${b - r} ${a + r},${b + 0.8 * r} ${a - r},${b + 0.8 * r}`;
    const marks = [
      image ? svg("image", {href: image, x: 0, y: 0, width, height, preserveAspectRatio: "none", class: "topview"})
        : svg("rect", {x: 0, y: 0, width, height, class: "blank"}),
      svg("polyline", {class: `path ${ep.success ? "success" : "failure"}`,
        points: ep.trajectory.map((p) => at(p).join(",")).join(" ")}),
    ];
    ep.queries.filter((q) => q.decision === "rejected" && q.waypoint).forEach((q) => {
      const [a, b] = at(q.waypoint);
      marks.push(svg("path", {class: "rejected", d: `M${a - r},${b - r}L${a + r},${b + r}M${a - r},${b + r}L${a + r},${b - r}`},
        title(`rejected waypoint ${point(q.waypoint)}: ${q.reason}`)));
    });
    ep.waypoints.forEach((w) => marks.push(svg("polygon", {class: "waypoint", points: triangle(at(w))},
      title(`accepted waypoint ${point(w)}`))));
    const [sa, sb] = at(ep.start);
    marks.push(svg("rect", {class: "start", x: sa - 0.7 * r, y: sb - 0.7 * r, width: 1.4 * r, height: 1.4 * r},
      title(`start ${point(ep.start)}`)));
    const [ga, gb] = at(ep.goal);
    marks.push(svg("circle", {class: "goal", cx: ga, cy: gb, r}, title(`goal ${point(ep.goal)}`)));
    for (const [step, kind] of ep.events) {
      const pose = ep.trajectory[step];
      if (kind === "trigger" && pose) {
        marks.push(svg("polygon", {class: "trigger", points: diamond(at(pose))}, title(`trigger at step ${step}`)));
      }
    }
    const drawing = svg("svg", {class: "picture", viewBox: box.join(" "),
      role: "img", "aria-label": `trajectory of episode ${ep.index}`}, ...marks);
    const legend = el("p", {class: "legend"}, ...[["success", "path (reached)"], ["failure", "path (failed)"],
      ["start", "start"], ["goal", "goal"], ["trigger", "trigger (stall)"], ["waypoint", "accepted waypoint"],
      ["rejected", "rejected waypoint"]].map(([c, text]) => el("span", {}, el("i", {class: `key ${c}`}), text)));
    return el("figure", {}, drawing, legend, image ? null : el("figcaption", {class: "note",
      text: `No map picture: ${note || "the map could not be drawn"}.`}));
  }

  function facts(ep) {
    const triggers = ep.events.filter((e) => e[1] === "trigger").map((e) => e[0]);
    const reached = ep.events.filter((e) => e[1] === "waypoint_reached").map((e) => e[0]);
    const low = ep.low_level_success === null ? "not flown"
      : `${ep.low_level_success ? "reached" : "failed"} in ${ep.low_level_steps} steps`;
    return [
      ["outcome", `${ep.success ? "reached the goal" : "failed"} in ${ep.steps} steps (optimal ${ep.optimal}), ` +
        `${ep.final_distance == null ? "?" : ep.final_distance.toFixed(1)} m from the goal at the end`],
      ["low level alone", low], ["start, goal", `${point(ep.start)} -> ${point(ep.goal)}`],
      ["triggers at steps", triggers.length ? triggers.join(", ") : "none"],
      ["waypoints reached at steps", reached.length ? reached.join(", ") : "none"],
    ];
  }

  function stateMap(q, k) {
    if (q.state_map === "kept") {
      return el("img", {src: `${run.state_maps}${q.image_sha256}.png`, alt: `the state map sent with query ${k + 1}`});
    }
    const why = q.state_map === "none" ? "no image sent (a text-only ablation)"
      : run.state_maps === null ? "state map not kept (run made before state maps were saved)"
        : "state map not kept (missing from state_maps/, e.g. lost to an interrupted run)";
    return el("p", {class: "no-image", text: why});
  }

  function query(q, k) {
    const prompt = run.prompt_head + q.prompt + run.prompt_tail;
    const fields = [
      ["decision", q.reason ? `${q.decision}: ${q.reason}` : q.decision],
      ["parsed waypoint", q.waypoint ? point(q.waypoint) : "none"],
      ["pose asked from", point(q.pose)],
      ["re-ask", q.reask ? "yes (a follow-up to a failed answer)" : "no"],
      ["model", q.model || "-"], ["server", q.server || "- (no server)"],
      ["latency", seconds(q.latency_s)], ["host overhead", seconds(q.overhead_s)],
      ["tokens", q.prompt_tokens == null && q.completion_tokens == null ? "not reported"
        : `${q.prompt_tokens ?? "-"} prompt, ${q.completion_tokens ?? "-"} completion`],
      ["retries", String(q.retries)],
      ["server errors", q.server_errors.length ? q.server_errors.map(e => e.join(": ")).join("\n") : "none"],
    ];
    return el("section", {class: "query", "data-query": k},
      el("h4", {}, `Query ${k + 1} at step ${q.step}: `,
        el("span", {class: `decision ${q.decision}`, "data-field": "decision", text: q.decision})),
      el("div", {class: "query-body"},
        el("div", {class: "state-map"}, stateMap(q, k)),
        el("div", {class: "exchange"},
          table(["", ""], fields, "fields"),
          el("h5", {text: "answer (raw text)"}),
          el("pre", {class: "answer", "data-field": "answer", text: q.answer ?? "(no answer: a client error)"}),
          el("details", {}, el("summary", {text: `prompt (${number(prompt.length)} characters)`}),
            el("pre", {class: "prompt", "data-field": "prompt", text: prompt})))));
  }

  function episode(map, ep) {
    return [
      el("h3", {text: `Episode ${ep.index}: ${ep.path}`}),
      el("div", {class: "overview"}, picture(map, ep), table(["", ""], facts(ep), "fields")),
      el("h3", {text: `${ep.queries.length} ${ep.queries.length === 1 ? "query" : "queries"}`}),
      ...ep.queries.map(query),
    ];
  }

  // ---------------------------------------------------------------- entry points

  function index(data) {
    run = data;
    header();
    tables();
    maps();
    window.addEventListener("hashchange", route);
    route();
    document.body.dataset.ready = "true";
  }

  function chunk(slug, k, episodes) {
    const entry = chunks.get(`${slug}/${k}`);
    if (entry) entry.resolve(episodes);
  }

  function failed(src) {
    document.getElementById("status").textContent =
      `${src} could not be loaded: the report folder is incomplete; rebuild it with \`wayfinder report RUN\`.`;
  }

  return {index, chunk, failed};
})();
