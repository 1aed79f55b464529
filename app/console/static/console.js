// The console's few behaviours: zoom and pan of the map, ticking in the queue, keyboard shortcuts on the
// review page.
(function () {
  const svg = document.getElementById("map");
  if (svg) {
    let [x, y, w, h] = svg.dataset.box.split(" ").map(Number);
    // marks keep their size on screen whatever the zoom
    // the scale bar: a round length (1, 2 or 5 times a power of ten metres) of at most 120 pixels
    const scale = () => {
      const r = svg.getBoundingClientRect();
      if (!r.width || !r.height) return;
      const mpp = Math.max(w / r.width, h / r.height); // metres per pixel (the view is fitted, "meet")
      const p = 10 ** Math.floor(Math.log10(120 * mpp));
      const len = [5, 2, 1].map((k) => k * p).find((m) => m / mpp <= 120) || p;
      document.getElementById("scale-bar").style.width = `${Math.round(len / mpp)}px`;
      document.getElementById("scale-text").textContent = len >= 1000 ? `${len / 1000} km` : `${len} m`;
    };
    const set = () => {
      svg.setAttribute("viewBox", `${x} ${y} ${w} ${h}`);
      svg.querySelectorAll("circle.pole").forEach((c) => c.setAttribute("r", (c.classList.contains("stable") || c.classList.contains("candidate") ? 0.004 : 0.007) * Math.max(w, h)));
      scale();
    };
    window.addEventListener("resize", scale);
    set();
    svg.addEventListener("wheel", (e) => {
      e.preventDefault();
      const r = svg.getBoundingClientRect();
      const fx = (e.clientX - r.left) / r.width, fy = (e.clientY - r.top) / r.height;
      const k = e.deltaY < 0 ? 0.8 : 1.25;
      x += fx * w * (1 - k); y += fy * h * (1 - k); w *= k; h *= k; set();
    }, { passive: false });
    let drag = null;
    svg.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY]; svg.style.cursor = "grabbing"; });
    window.addEventListener("mouseup", () => { drag = null; svg.style.cursor = "grab"; });
    window.addEventListener("mousemove", (e) => {
      if (!drag) return;
      const r = svg.getBoundingClientRect();
      x -= (e.clientX - drag[0]) * w / r.width; y -= (e.clientY - drag[1]) * h / r.height;
      drag = [e.clientX, e.clientY]; set();
    });
  }
  // the queue's batch form: tick all, and how many are ticked
  const all = document.getElementById("select-all");
  const picks = document.querySelectorAll("input.pick");
  const count = () => {
    const n = [...picks].filter((p) => p.checked).length;
    const label = document.getElementById("picked");
    if (label) label.textContent = `${n} ticked`;
  };
  if (all) all.addEventListener("change", () => { picks.forEach((p) => { p.checked = all.checked; }); count(); });
  picks.forEach((p) => p.addEventListener("change", count));
  const nav = document.querySelector(".queue-nav");
  const form = document.getElementById("decide");
  document.addEventListener("keydown", (e) => {
    if (e.target.tagName === "TEXTAREA" || e.target.tagName === "INPUT" || e.ctrlKey || e.metaKey || e.altKey) return;
    if (nav && (e.key === "j" || e.key === "ArrowRight") && nav.dataset.next) location.href = `/console/changes/${nav.dataset.next}`;
    if (nav && (e.key === "k" || e.key === "ArrowLeft") && nav.dataset.prev) location.href = `/console/changes/${nav.dataset.prev}`;
    if (form && e.key === "a") { e.preventDefault(); document.getElementById("accept").click(); }
    if (form && e.key === "r") {
      e.preventDefault();
      const note = document.getElementById("note");
      if (!note.value.trim()) { note.focus(); note.placeholder = "a reason, then Reject"; } else document.getElementById("reject").click();
    }
  });
})();
