"""What `attctl telemetry` may write to a terminal: text from the wire with nothing that can drive it.

Anyone who reaches the Zenoh network can publish keys and payloads; printed raw, an ESC sequence sets the
window title, clears the screen, moves the cursor over earlier lines, or (with some terminals) answers
back. `safe_text` replaces every character that is not plain printable text with a visible JSON-style
escape (`\\u001b`), so the line shows what was sent and nothing acts on the terminal:

- C0 controls U+0000–U+001F, tab and newline included (a newline inside a payload would forge a line of
  its own; the tool writes its own line ends after sanitising), DEL U+007F and C1 controls U+0080–U+009F
  (U+009B is a one-character CSI);
- the format characters that reorder or hide text (bidi embeddings, overrides and isolates, zero-width
  spaces and joiners, the BOM, soft hyphen, line and paragraph separators, interlinear annotation).

The escapes are valid inside a JSON string, so a JSON line stays JSON with the same meaning.
"""

from __future__ import annotations

import contextlib
import re
import sys

#: Characters replaced by `safe_text` (module docstring).
UNSAFE = re.compile("[\x00-\x1f\x7f-\x9f\u00ad\u061c\u180e\u200b-\u200f\u2028-\u202e\u2060-\u206f\ufeff"
                    "\ufff9-\ufffb]")
#: Longest line `attctl telemetry` prints for one sample, characters (longer ones end in "...").
LINE_MAX = 1000


def _escape(m: re.Match[str]) -> str:
    return f"\\u{ord(m.group()):04x}"


def safe_text(text: str, limit: int | None = None) -> str:
    """`text` with every unsafe character (module docstring) replaced by its `\\uXXXX` escape; cut to
    `limit` characters (ending in "...") when given."""
    if UNSAFE.search(text):
        text = UNSAFE.sub(_escape, text)
    if limit is not None and len(text) > limit:
        text = text[: max(0, limit - 3)] + "..."
    return text


def warn(message: str) -> None:
    """One line on stderr, "attctl telemetry: <message>" (sanitised; never raises: stderr may be gone)."""
    with contextlib.suppress(Exception):
        print(f"attctl telemetry: {safe_text(message, LINE_MAX)}", file=sys.stderr, flush=True)
