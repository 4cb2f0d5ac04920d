"""What of a recording's layout the viewer shows whole at the size of the docs' screenshots.

Measured in the real viewer at 1600 x 1000 points: a title takes 5.5 to 5.7 points a character
(counted here as 6), a view's title bar about 110 points of icons and margins, a tab's header about
40 points besides its name.
"""

from __future__ import annotations

WIDTH = 1600  # points, the docs' screenshots
CHAR = 6.0
VIEW_ICONS = 110
TAB_CHROME = 40
TABS, HORIZONTAL, VERTICAL, GRID = 1, 2, 3, 4  # Rerun's ContainerKind


def title_chars(columns: int) -> int:
    """The longest view title shown whole in a panel that shares the window's width with ``columns - 1`` others."""
    return int((WIDTH / columns - VIEW_ICONS) / CHAR)


def cut_titles(layout: dict) -> list[str]:
    """The view titles and tab rows of ``layout`` (:func:`accfb_mujoco.recording.blueprint_layout`) that
    the viewer would cut at :data:`WIDTH`, each as a line saying what and by how much."""
    views, containers = layout["views"], layout["containers"]
    columns = {}  # how many panels share the window's width, from the outermost container in
    children = {c for k in containers.values() for c in k["contents"]}
    roots = [k for k in containers if k not in children]

    def walk(node: str, share: int) -> None:
        if node in views:
            columns[node] = share
            return
        c = containers[node]
        n = len(c["contents"]) or 1
        inner = share * {GRID: min(c["grid_columns"] or n, n), HORIZONTAL: n}.get(c["kind"], 1)
        for child in c["contents"]:
            walk(child, inner)

    for root in roots:
        walk(root, 1)
    cut = [
        f"{views[v]['name']!r}: {len(views[v]['name'])} > {title_chars(n)} characters"
        for v, n in columns.items()
        if len(views[v]["name"] or "") > title_chars(n)
    ]
    for c in containers.values():
        if c["kind"] == TABS:
            names = [(containers.get(x) or views.get(x) or {}).get("name") or "" for x in c["contents"]]
            width = sum(len(name) * CHAR + TAB_CHROME for name in names)
            if width > WIDTH:
                cut.append(f"tabs {names}: {width:.0f} > {WIDTH} points")
    return cut
