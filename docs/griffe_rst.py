"""A Griffe extension for the API reference: reST markup in docstrings -> Markdown.

The docstrings of the project are Google style with a little reStructuredText inside
(``:math:`...```, ``:class:`...```, ``.. math::`` blocks, ``Example::`` literal blocks), which
Sphinx would render and mkdocstrings would print verbatim. The site loads no JavaScript from
outside, so there is no LaTeX renderer either. This extension rewrites each docstring before it
is parsed:

- ``.. math::`` and ``.. code-block::`` blocks become fenced code blocks;
- ``:math:`x``` becomes a code span, with the common LaTeX commands turned into Unicode
  (``\\theta`` -> θ, ``\\mid`` -> |, ``^\\top`` -> ᵀ, ``\\frac{a}{b}`` -> (a)/(b), ...);
- ``:class:`~pkg.mod.Name```, ``:func:``, ``:meth:``, ``:mod:``, ``:attr:`` become code spans
  of the (short) name;
- a paragraph ending in ``::`` ends in ``:`` (its indented block is a Markdown code block).

Enabled in ``mkdocs.yml`` under the python handler's ``extensions``.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

__all__ = ["RstToMarkdown", "latex_to_unicode", "rst_to_markdown"]

_SYMBOLS = {
    "alpha": "α",
    "beta": "β",
    "gamma": "γ",
    "Gamma": "Γ",
    "delta": "δ",
    "Delta": "Δ",
    "epsilon": "ε",
    "varepsilon": "ε",
    "eta": "η",
    "theta": "θ",
    "kappa": "κ",
    "lambda": "λ",
    "mu": "μ",
    "nu": "ν",
    "xi": "ξ",
    "pi": "π",
    "rho": "ρ",
    "sigma": "σ",
    "Sigma": "Σ",
    "tau": "τ",
    "phi": "φ",
    "varphi": "φ",
    "psi": "ψ",
    "omega": "ω",
    "Omega": "Ω",
    "ell": "ℓ",
    "mid": "|",
    "sum": "Σ",
    "prod": "Π",
    "int": "∫",
    "le": "≤",
    "leq": "≤",
    "ge": "≥",
    "geq": "≥",
    "ne": "≠",
    "neq": "≠",
    "approx": "≈",
    "sim": "~",
    "in": "∈",
    "subset": "⊂",
    "to": "→",
    "mapsto": "↦",
    "rightarrow": "→",
    "infty": "∞",
    "cdot": "·",
    "times": "×",
    "otimes": "⊗",
    "partial": "∂",
    "nabla": "∇",
    "langle": "⟨",
    "rangle": "⟩",
    "pm": "±",
    "mp": "∓",
    "dots": "...",
    "ldots": "...",
    "cdots": "...",
    "propto": "∝",
    "|": "‖",
    "top": "ᵀ",
    "lvert": "|",
    "rvert": "|",
    "{": "{",
    "}": "}",
    "exp": "exp",
    "log": "log",
    "sin": "sin",
    "cos": "cos",
    "min": "min",
    "max": "max",
    "arccos": "arccos",
    "arcsin": "arcsin",
    "det": "det",
    "quad": "  ",
    "qquad": "    ",
    ",": " ",
    ";": " ",
    ":": " ",
    "!": "",
    " ": " ",
    "left": "",
    "right": "",
    "big": "",
    "Big": "",
}
_FONTS = r"mathbb|mathbf|mathcal|mathrm|operatorname|text|textrm|mathit|boldsymbol|bm"


def latex_to_unicode(tex: str) -> str:
    """Best-effort LaTeX -> plain Unicode for short formulas (``\\theta^\\top x`` -> θᵀ x)."""
    s = tex
    s = re.sub(r"\\(?:begin|end)\{\w+\}", "", s)
    s = re.sub(r"\\\\[ \t]*$", "", s, flags=re.M).replace("\\\\", " ").replace("&", " ")
    s = re.sub(r"\\tfrac12|\\frac12|\\tfrac\{1\}\{2\}|\\frac\{1\}\{2\}", "½", s)
    s = s.replace("\\{", "\x00").replace("\\}", "\x01")  # literal braces survive
    for _ in range(3):  # nested fractions
        s = re.sub(
            r"\\[td]?frac\{([^{}]*)\}\{([^{}]*)\}",
            lambda m: f"{_group(m.group(1))}/{_group(m.group(2))}",
            s,
        )
    s = re.sub(r"\\sqrt\{([^{}]*)\}", r"√(\1)", s)
    s = re.sub(r"\\(?:hat|widehat)\s*\{?(\w)\}?", "\\1\u0302", s)
    s = re.sub(r"\\(?:overline|bar)\{([^{}]*)\}", r"mean(\1)", s)
    s = re.sub(rf"\\(?:{_FONTS})\{{([^{{}}]*)\}}", r"\1", s)
    s = re.sub(r"\^\{?\\top\}?", "ᵀ", s)
    s = re.sub(r"([_^])\{([^{}]{2,})\}", r"\1(\2)", s)
    s = re.sub(r"\\([A-Za-z]+|[|{},;:! ])", lambda m: _SYMBOLS.get(m.group(1), m.group(1)), s)
    s = s.replace("{", "").replace("}", "").replace("\x00", "{").replace("\x01", "}")
    return "\n".join(re.sub(r"[ \t]+", " ", line).strip() for line in s.splitlines())


def _group(text: str) -> str:
    """A fraction's numerator or denominator, in parentheses unless it is one token."""
    text = text.strip()
    return text if re.fullmatch(r"\\?\w+", text) else f"({text})"


def _code_span(text: str) -> str:
    text = text.strip()
    ticks = "``" if "`" in text else "`"
    return f"{ticks}{text}{ticks}"


_ROLE = re.compile(r":(?:py:)?(class|func|meth|mod|attr|data|exc|obj|const|ref):`~?([^`]+)`")
_MATH_ROLE = re.compile(r":math:`([^`]+)`")
_DIRECTIVE = re.compile(
    r"^(?P<indent>[ \t]*)\.\. (?P<kind>math|code-block|code)::[ \t]*(?P<arg>.*)$"
)


def _role(match: re.Match) -> str:
    target = match.group(2)
    label = target.split("<")[0].strip() if "<" in target else target
    if match.group(0).split("`")[1].startswith("~") or match.group(1) in ("meth", "attr"):
        label = label.split(".")[-1]
    return _code_span(label)


def _directives(lines: list[str]) -> list[str]:
    out: list[str] = []
    i = 0
    while i < len(lines):
        m = _DIRECTIVE.match(lines[i])
        if not m:
            out.append(lines[i])
            i += 1
            continue
        indent, kind, arg = m.group("indent"), m.group("kind"), m.group("arg").strip()
        body: list[str] = []
        i += 1
        while i < len(lines) and (
            not lines[i].strip() or len(lines[i]) - len(lines[i].lstrip()) > len(indent)
        ):
            body.append(lines[i])
            i += 1
        while body and not body[-1].strip():
            body.pop()
        while body and not body[0].strip():
            body.pop(0)
        width = min((len(b) - len(b.lstrip()) for b in body if b.strip()), default=0)
        body = [b[width:] for b in body]
        if kind == "math":
            body = latex_to_unicode("\n".join(([arg] if arg else []) + body)).splitlines()
            lang = "text"
        else:
            lang = arg or "python"
        if out and out[-1].strip():
            out.append("")
        out.extend(
            [f"{indent}```{lang}", *(f"{indent}{b}" if b else "" for b in body), f"{indent}```", ""]
        )
    return out


def rst_to_markdown(text: str) -> str:
    """Rewrite the reST constructs of one docstring (see the module docstring)."""
    lines = _directives(text.splitlines())
    text = "\n".join(lines)
    text = _MATH_ROLE.sub(lambda m: _code_span(latex_to_unicode(m.group(1))), text)
    text = _ROLE.sub(_role, text)
    text = re.sub(r"(\S)::[ \t]*$", r"\1:", text, flags=re.M)  # "Example::" -> "Example:"
    return text


class RstToMarkdown(griffe.Extension):
    """Rewrite reST markup of every docstring into Markdown before mkdocstrings renders it."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = rst_to_markdown(obj.docstring.value)
