// Runs the operator page's script in node against canned API answers, with a minimal DOM:
// node page_dom.js PAGE.js DATA.json POLLS -> prints the page's text, then each request made.
"use strict";
const fs = require("fs");
const [pageFile, dataFile, polls] = process.argv.slice(2);
const data = JSON.parse(fs.readFileSync(dataFile, "utf8"));
class El {
  constructor(tag) { this.tag = tag; this.children = []; this._text = ""; this.className = ""; this.dataset = {}; this.style = {}; this.id = ""; }
  get textContent() { return [this._text, ...this.children.map(c => c.textContent)].filter(Boolean).join(" | "); }
  set textContent(t) { this._text = String(t); this.children = []; }
  appendChild(c) { this.children.push(c); c.parent = this; return c; }
  append(...cs) { for (const c of cs) this.appendChild(c); }
  remove() { if (this.parent) this.parent.children = this.parent.children.filter(x => x !== this); }
  get rows() { return this.children.filter(c => c.tag === "tr"); }
  deleteRow(i) { const r = this.rows[i]; this.children = this.children.filter(x => x !== r); }
  addEventListener() {}
  set src(u) { this._src = u; if (this.onload) this.onload(); }
  get src() { return this._src; }
}
const byId = {status: new El("p"), cells: new El("div"), login: new El("form"), token: new El("input")};
global.document = {createElement: t => new El(t), getElementById: id => byId[id]};
const store = {"binpick-token": "tok"};
global.sessionStorage = {getItem: k => store[k] || null, setItem: (k, v) => { store[k] = v; }, removeItem: k => { delete store[k]; }};
global.location = {hash: "", pathname: "/"};
global.history = {replaceState() {}};
global.URL = {createObjectURL: () => "blob:picture", revokeObjectURL() {}};
const calls = [];
global.fetch = async (path, opts) => {
  calls.push(path + (opts.headers["If-None-Match"] ? " if-none-match" : ""));
  if (path.endsWith(".png")) return {ok: true, status: 200, blob: async () => "png", headers: {get: () => '"v1"'}};
  return {ok: true, status: 200, json: async () => data[path]};
};
const timers = require("timers");
let left = Number(polls);
global.setTimeout = (f) => { if (--left > 0) timers.setTimeout(f, 50); };
eval(fs.readFileSync(pageFile, "utf8"));
timers.setTimeout(() => { console.log(byId.status.textContent); console.log(byId.cells.textContent); console.log(calls.join("\n")); }, 50 * Number(polls) + 300);
