"""
Parameter tables of the node pages, generated from the nodes' ``ParamSpec`` declarations.

``python -m lhd_smpc.tools.param_docs`` rewrites, in every ``doc/nodes/<node>.md``, the table
between ``<!-- parameters: <node> -->`` and ``<!-- end parameters -->`` from the declarations
in ``lhd_smpc/nodes/<node>.py``; a node without a page gets a new page holding only its table.
``--check`` changes nothing and exits with status 1, naming the stale pages, when a table
differs from the declarations.

A node is a module of ``lhd_smpc.nodes`` with a ``main`` and parameter declarations. Its
declarations are the sequence it names ``PARAMETERS`` or, without one, ``SPECS``; a module with
neither contributes every module-level sequence of ``ParamSpec`` (in definition order, each name
once). So a new parameter, or a new node module, needs no change here: rerun the command.
"""

import argparse
import importlib
from pathlib import Path
import pkgutil
import sys

END_MARKER = '<!-- end parameters -->'
DECLARATION_NAMES = ('PARAMETERS', 'SPECS')
HEADER = ('| parameter | default | unit | range / choices | description |',
          '|---|---|---|---|---|')
NODE_PACKAGE = 'lhd_smpc.nodes'
ROOT = Path(__file__).resolve().parents[2]
PAGES = ROOT / 'doc' / 'nodes'
NOTE = ('The table between the `parameters` markers is generated from the `ParamSpec` '
        'declarations in `lhd_smpc/nodes/{node}.py` by `python -m lhd_smpc.tools.param_docs`; '
        'edit the declarations and rerun it, not the table.')


def start_marker(node):
    """Return the line that opens the generated table of ``node``."""
    return f'<!-- parameters: {node} -->'


def is_spec(value):
    """Whether ``value`` is a parameter declaration (a ``ParamSpec``, by its fields)."""
    return all(hasattr(value, field) for field in ('name', 'default', 'description', 'check'))


def _is_spec_sequence(value):
    return (isinstance(value, (list, tuple)) and len(value) > 0
            and all(is_spec(item) for item in value))


def declared_specs(module):
    """Return the ``ParamSpec`` sequence a node module declares, each name once, in order."""
    for name in DECLARATION_NAMES:
        value = getattr(module, name, None)
        if _is_spec_sequence(value):
            return tuple(value)
    specs = {}
    for value in vars(module).values():
        if _is_spec_sequence(value):
            for spec in value:
                specs.setdefault(spec.name, spec)
    return tuple(specs.values())


def node_specs():
    """Return ``{node: specs}`` for every node module of ``lhd_smpc.nodes``, sorted by name."""
    package = importlib.import_module(NODE_PACKAGE)
    nodes = {}
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda info: info.name):
        module = importlib.import_module(f'{NODE_PACKAGE}.{info.name}')
        specs = declared_specs(module)
        if specs and callable(getattr(module, 'main', None)):
            nodes[info.name] = specs
    return nodes


def format_value(value):
    """Write a parameter value as in a YAML parameter file (``true``, ``'odom'``, ``1.0e-06``)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        text = repr(value)
        mantissa, exponent = text.split('e') if 'e' in text else (text, '')
        if exponent and '.' not in mantissa:
            text = f'{mantissa}.0e{exponent}'
        return text
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(format_value(item) for item in value) + ']'
    return repr(value)


def format_range(spec):
    """Write the limits of ``spec``: choices, an interval, or ``-`` (per item for lists)."""
    choices = tuple(getattr(spec, 'choices', ()) or ())
    if choices:
        return ', '.join(f'`{choice}`' for choice in choices)
    low, high = getattr(spec, 'low', None), getattr(spec, 'high', None)
    if low is None and high is None:
        return '-'
    if low is not None and high is not None:
        text = f'[{format_value(low)}, {format_value(high)}]'
    elif low is not None:
        text = f'>= {format_value(low)}'
    else:
        text = f'<= {format_value(high)}'
    return text + (' each' if isinstance(spec.default, (list, tuple)) else '')


def _cell(text):
    """Escape a table cell: a ``|`` in a description would end the cell."""
    return ' '.join(str(text).split()).replace('|', '\\|')


def parameter_table(specs):
    """Markdown rows ``| parameter | default | unit | range / choices | description |``."""
    rows = list(HEADER)
    for spec in specs:
        read_only = ' (read-only)' if getattr(spec, 'read_only', False) else ''
        description = spec.description + read_only
        rows.append(f'| `{spec.name}` | `{_cell(format_value(spec.default))}` | '
                    f'{_cell(getattr(spec, "unit", "") or "-")} | {_cell(format_range(spec))} | '
                    f'{_cell(description)} |')
    return '\n'.join(rows)


def render(text, node, specs):
    """Return ``text`` with the generated table of ``node`` replaced by the one of ``specs``."""
    lines = text.splitlines()
    marker = start_marker(node)
    if marker not in lines:
        raise ValueError(f'no line {marker!r}')
    start = lines.index(marker)
    try:
        end = lines.index(END_MARKER, start + 1)
    except ValueError:
        raise ValueError(f'{marker!r} without a following {END_MARKER!r}') from None
    body = parameter_table(specs).splitlines()
    return '\n'.join(lines[:start + 1] + body + lines[end:]) + '\n'


def new_page(node, specs):
    """Return a page for a node that has none yet: its title, the note and its table."""
    return render(f'# `{node}`\n\n{NOTE.format(node=node)}\n\n## Parameters\n\n'
                  f'{start_marker(node)}\n{END_MARKER}\n', node, specs)


def stale_pages(pages=PAGES, nodes=None):
    """Return ``{path: expected text}`` of every page that differs from the declarations."""
    nodes = node_specs() if nodes is None else nodes
    stale = {}
    for node, specs in nodes.items():
        path = Path(pages) / f'{node}.md'
        text = path.read_text() if path.is_file() else None
        expected = new_page(node, specs) if text is None else render(text, node, specs)
        if expected != text:
            stale[path] = expected
    return stale


def orphan_pages(pages=PAGES, nodes=None):
    """Return the node pages whose name is not a node (a node renamed or removed)."""
    nodes = node_specs() if nodes is None else nodes
    return sorted(path for path in Path(pages).glob('*.md') if path.stem not in nodes)


def main(argv=None):
    """Rewrite the parameter tables, or with ``--check`` report the stale ones (status 1)."""
    parser = argparse.ArgumentParser(prog='python -m lhd_smpc.tools.param_docs',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('--check', action='store_true',
                        help='change nothing; exit 1 if a table is stale or a page orphaned')
    parser.add_argument('--pages', type=Path, default=PAGES,
                        help=f'folder of the node pages (default: {PAGES})')
    args = parser.parse_args(argv)
    nodes = node_specs()
    stale = stale_pages(args.pages, nodes)
    orphans = orphan_pages(args.pages, nodes)
    for path in orphans:
        print(f'{path}: no node {path.stem!r} in {NODE_PACKAGE}', file=sys.stderr)
    if args.check:
        for path in sorted(stale):
            print(f'{path}: parameter table is stale; run python -m lhd_smpc.tools.param_docs',
                  file=sys.stderr)
        return 1 if stale or orphans else 0
    args.pages.mkdir(parents=True, exist_ok=True)
    for path, text in sorted(stale.items()):
        path.write_text(text)
        print(f'wrote {path}')
    return 1 if orphans else 0


if __name__ == '__main__':
    sys.exit(main())
