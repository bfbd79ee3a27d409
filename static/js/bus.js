// A named-event bus: a module asks for work that another does without importing it, so
// the page's modules import each other in one direction only (no import cycles).
// Events: "tab-shown" (name), "checkpoints-loaded" (run), "runs-stale", "curves-drawn".

const handlers = new Map();

export function on(name, fn) {
  if (!handlers.has(name)) handlers.set(name, []);
  handlers.get(name).push(fn);
}

export function emit(name, ...args) {
  for (const fn of handlers.get(name) ?? []) fn(...args);
}
