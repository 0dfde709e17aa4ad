// The precision heatmap in the page (explorer/ui/heatmap_canvas.py says what the traits
// hold). A press outlines the cell under the pointer and a move shows its tip beside the
// pointer at once: neither waits for the kernel, which may be busy rendering the previous
// cell's images. The picture has pixel_ratio pixels per CSS pixel, so it stays sharp on a
// HiDPI screen; every rectangle is in picture pixels.

const same = (a, b) => a.length === b.length && a.every((v, k) => v === b[k]);

function render({ model, el }) {
  const canvas = document.createElement("canvas");
  canvas.className = "explorer-heatmap-canvas";
  const tip = document.createElement("div");
  tip.className = "explorer-heatmap-tip";
  el.classList.add("explorer-heatmap");
  el.append(canvas, tip);
  const context = canvas.getContext("2d");
  let picture = null;
  let loads = 0;
  let shown = model.get("selected"); // the outlined cell's index
  let pending = null; // the page's last click, until the kernel has done it
  let hovered = null;

  const cellOf = (index) => model.get("cells").find((c) => same(c.index, index));

  const paint = () => {
    if (!picture) return;
    context.drawImage(picture, 0, 0);
    const cell = shown.length ? cellOf(shown) : null;
    if (!cell) return;
    const { colour, width } = model.get("outline");
    const [left, top, right, bottom] = cell.rect;
    context.strokeStyle = colour;
    context.lineWidth = width;
    context.strokeRect(left, top, right - left, bottom - top);
  };

  const load = () => {
    const data = model.get("picture");
    const mine = ++loads;
    if (!data || !data.byteLength) return;
    createImageBitmap(new Blob([data], { type: "image/png" })).then((bitmap) => {
      if (mine !== loads) return; // a newer picture came meanwhile
      const ratio = model.get("pixel_ratio") || 1;
      canvas.width = bitmap.width;
      canvas.height = bitmap.height;
      canvas.style.width = `${bitmap.width / ratio}px`;
      canvas.style.height = `${bitmap.height / ratio}px`;
      picture = bitmap;
      paint();
      el.dataset.drawn = String(mine); // (tests and benchmarks wait for it)
    });
  };

  // The cell under a mouse event (the same rule as HeatmapView.cell_at_pixel).
  const at = (event) => {
    const box = canvas.getBoundingClientRect();
    if (!picture || !box.width || !box.height) return null;
    const x = ((event.clientX - box.left) * canvas.width) / box.width;
    const y = ((event.clientY - box.top) * canvas.height) / box.height;
    return model.get("cells").find(({ rect: [l, t, r, b] }) => l <= x && x < r && t <= y && y < b)
      || null;
  };

  // The tip sits below right of the pointer, or left / above it where the widget ends.
  const placeTip = (event) => {
    const box = el.getBoundingClientRect();
    const x = event.clientX - box.left, y = event.clientY - box.top;
    const gap = 14;
    const left = x + gap + tip.offsetWidth <= box.width ? x + gap : x - gap - tip.offsetWidth;
    const top = y + gap + tip.offsetHeight <= box.height ? y + gap : y - gap - tip.offsetHeight;
    tip.style.left = `${Math.max(0, left)}px`;
    tip.style.top = `${Math.max(0, top)}px`;
  };

  const showTip = (cell, event) => {
    if (cell !== hovered) {
      hovered = cell;
      tip.style.display = cell ? "block" : "none";
      if (cell) tip.textContent = cell.tip;
    }
    if (cell) placeTip(event);
  };

  canvas.addEventListener("mousedown", (event) => {
    if (event.button !== 0) return;
    const cell = at(event);
    if (!cell) return;
    shown = pending = cell.index;
    paint();
    model.send({ type: "click", index: cell.index });
  });
  canvas.addEventListener("mousemove", (event) => showTip(at(event), event));
  canvas.addEventListener("mouseleave", () => showTip(null));

  model.on("change:selected", () => {
    const selected = model.get("selected");
    if (pending && !same(selected, pending)) return; // an earlier click's, or a late one
    pending = null;
    shown = selected;
    paint();
  });
  model.on("msg:custom", (message) => {
    if (message.type === "done" && pending && same(message.index, pending)) {
      pending = null; // the kernel did the click; its selected stands (a failed click's too)
      shown = model.get("selected");
      paint();
    }
  });
  model.on("change:picture", load);
  model.on("change:cells", () => {
    hovered = null;
    tip.style.display = "none";
    paint();
  });
  model.on("change:outline", paint);
  load();
  return () => {
    loads += 1; // a picture still decoding is dropped
  };
}

export default { render };
