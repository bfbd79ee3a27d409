"""The page's ES modules import each other in one direction only (issue 23): a cycle makes
a module's bindings undefined while the other half of the cycle is still loading."""

import re
from pathlib import Path

JS = Path(__file__).resolve().parents[1] / "static" / "js"
IMPORT = re.compile(r'^import\s+(?:[^;]*?from\s+)?"\./([\w-]+\.js)";', re.M)


def graph() -> dict[str, set[str]]:
    return {p.name: set(IMPORT.findall(p.read_text())) for p in JS.glob("*.js")}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    found, state = [], {}

    def visit(node, path):
        state[node] = "open"
        for nxt in sorted(g.get(node, ())):
            if state.get(nxt) == "open":
                found.append([*path[path.index(nxt) :], nxt])
            elif nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = "done"

    for node in sorted(g):
        if node not in state:
            visit(node, [node])
    return found


def test_the_page_modules_have_no_import_cycle():
    g = graph()
    assert "main.js" in g and len(g) > 10  # the parse found the modules and their imports
    assert g["main.js"] >= {"api.js", "runs.js", "tabs.js"}
    assert cycles(g) == []


def test_every_module_loads_from_main():
    """A module that only listens on the bus must still be imported by someone."""
    g, seen, todo = graph(), set(), ["main.js"]
    while todo:
        node = todo.pop()
        if node not in seen:
            seen.add(node)
            todo.extend(g.get(node, ()))
    assert set(g) - {"studies.js"} == seen  # studies.js: a classic script of its own


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a.js": {"b.js"}, "b.js": {"c.js"}, "c.js": {"a.js"}}) == [
        ["a.js", "b.js", "c.js", "a.js"]
    ]


def test_every_script_of_the_page_lies_under_static_js():
    root = JS.parent
    assert not list(root.glob("*.js")), "scripts belong in static/js/"
    html = (root / "index.html").read_text()
    for src in re.findall(r'<script[^>]*src="([^"]+)"', html):
        if src.startswith("/static/"):
            assert (root / src.removeprefix("/static/")).is_file(), src
