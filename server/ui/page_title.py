"""The browser tab's title (``document.title``), set from the server.

viser 1.1.1 has no call for it: ``ViserServer(label=...)`` and ``gui.set_panel_label`` name the
control panel, and the tab keeps the "Viser" of viser's index.html. So the page carries the title
in a hidden element of its own (``<span data-igbt-title="..." hidden>``, a GUI HTML element whose
content the server updates like any other), and one small script, sent once and replayed by
viser to every page that connects, copies it into ``document.title`` twice a second. An update
is one small HTML message that replaces the last one (nothing piles up in viser's message buffer,
which keeps every script it was ever sent).
"""

from __future__ import annotations

import html

import viser
from viser import _messages

ATTRIBUTE = "data-igbt-title"

SCRIPT = f"""
if (!window.__igbtTitle) {{
  window.__igbtTitle = setInterval(() => {{
    const el = document.querySelector("[{ATTRIBUTE}]");
    const text = el && el.getAttribute("{ATTRIBUTE}");
    if (text && document.title !== text) document.title = text;
  }}, 500);
}}
"""


def markup(text: str) -> str:
    """The hidden element that carries ``text``."""
    return f'<span {ATTRIBUTE}="{html.escape(text, quote=True)}" hidden></span>'


class PageTitle:
    """The tab title of every page of ``server``; assign :attr:`text` to change it."""

    def __init__(self, server: viser.ViserServer, text: str) -> None:
        self._text = text
        self._html = server.gui.add_html(markup(text), order=1e9)  # last in the panel, and empty
        server.gui._websock_interface.queue_message(_messages.RunJavascriptMessage(source=SCRIPT))

    @property
    def text(self) -> str:
        return self._text

    @text.setter
    def text(self, value: str) -> None:
        if value != self._text:
            self._text = value
            self._html.content = markup(value)
