"""The ``irpo-data`` command line. Each command parses, calls one library function, renders.

Library errors (:class:`irpo_data.base.errors.IrpoError`) become one line on stderr and a
non-zero exit in :class:`_Group`, the one place that does it. Data commands never import torch:
the trainer commands import ``irpo_train`` inside their bodies.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from typer.core import TyperGroup

from irpo_cli import help_text
from irpo_cli.options import CardOpt, StoreOpt, ref_argument
from irpo_cli.options import open_named as _open
from irpo_cli.output import (
    TABLE_ROWS,
    CreatedFormatOpt,
    Format,
    FormatOpt,
    OutOpt,
    console,
    emit_preview,
    emit_record,
    emit_rows,
    emit_table,
    err_console,
    print_created,
    short,
    silence_stdout,
    version_record,
)
from irpo_data.base import interrupts
from irpo_data.base.errors import InvalidData, IrpoError


class _Group(TyperGroup):
    """Turns every library error into one line on stderr and its exit code: the one place.

    The training and card commands are added on first need (a lookup of one of them, ``--help``,
    an unknown name): building their options reads the trainers' config classes from source,
    which data commands such as ``list`` need not pay for at start-up."""

    _more_loaded = False

    def _load_more(self) -> None:
        if not self._more_loaded:
            self._more_loaded = True
            for name, command in _more_commands().items():
                self.commands.setdefault(name, command)

    def list_commands(self, ctx: typer.Context) -> list[str]:
        self._load_more()
        return super().list_commands(ctx)

    def get_command(self, ctx: typer.Context, cmd_name: str):
        if cmd_name not in self.commands:
            self._load_more()
        return super().get_command(ctx, cmd_name)

    def invoke(self, ctx: typer.Context):
        try:
            return super().invoke(ctx)
        except IrpoError as e:
            typer.echo(f"error: {e}", err=True)
            ctx.exit(e.exit_code)
        except (KeyboardInterrupt, BrokenPipeError) as stop:  # before OSError (a broken pipe is)
            ctx.exit(_stopped(stop))
        except OSError as e:  # a path the user named: missing folder, no permission, …
            typer.echo(f"error: {e.strerror or e}: {e.filename or ''}".rstrip(": "), err=True)
            ctx.exit(1)


help_text.install()  # --help rewrapped: no word left alone on a line

app = typer.Typer(
    cls=_Group,
    help="Versioned demonstration datasets for the IRPO loop (Gong et al., ICML 2024).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
import_app = typer.Typer(help="Import demonstrations as a new version.", no_args_is_help=True)
export_app = typer.Typer(help="Export a version for other tools.", no_args_is_help=True)
plot_app = typer.Typer(help="PNG plots of a version's goals and of PPO learning curves.",
                       no_args_is_help=True)


def _print_version(value: bool) -> None:
    if value:
        from irpo_data.core.manifest import code_version

        typer.echo(f"irpo-data {code_version()}")
        raise typer.Exit()


@app.callback()
def _options(version: Annotated[bool, typer.Option(
        "--version", callback=_print_version, is_eager=True,
        help="Print the version and exit.")] = False) -> None:
    """Versioned demonstration datasets for the IRPO loop (Gong et al., ICML 2024)."""


app.add_typer(import_app, name="import")
app.add_typer(export_app, name="export")
app.add_typer(plot_app, name="plot")

NameOpt = Annotated[
    str | None, typer.Option("--name", help="Name of the new version (else the next vN).")
]
TaskOpt = Annotated[
    str | None, typer.Option("--task", help="Task card (datasets/<task>.toml) that keys goals.")
]
AllowNanOpt = Annotated[
    bool, typer.Option("--allow-nan", help="Accept NaN/inf in observations, actions, rewards.")
]
PngOpt = Annotated[Path, typer.Option("--out", help="The PNG file to write.")]


def _created(version, fmt: str = "table", **extra) -> None:
    """The new version's name and id; for content already in the store, the names it has; or,
    with ``fmt`` json, its record (``extra`` added)."""
    if fmt == "json":
        emit_record(version_record(version, **extra), "json")
    else:
        print_created(version)


# -- the store ------------------------------------------------------------------------------


@app.command()
def init(where: Annotated[str | None, typer.Argument(
             help="The store: a folder or s3://bucket/prefix (as --store).",
             show_default=False)] = None,
         store: StoreOpt = None) -> None:
    """Create a store (./irpo-store, or WHERE, --store PATH or $IRPO_STORE); s3://bucket/prefix
    makes it on object storage (AWS_ENDPOINT_URL and the AWS keys say where and as whom)."""
    from irpo_data import init_store

    if where is not None and store is not None and where != store:
        raise InvalidData(f"two stores named: {where} and --store {store}; give one")
    s = init_store(where if where is not None else store)
    console.print(f"store ready at {s.location}")


@app.command("list")
def list_(store: StoreOpt = None, fmt: FormatOpt = "table", out: OutOpt = None) -> None:
    """A table of versions: name, id, task, episodes, steps, op, parents, created (broken
    versions too, marked BROKEN, with the reason on stderr); in json, csv and parquet the names
    and parents are lists."""
    s = _open(store)
    index = s.name_index()
    versions, broken = s.scan_versions()
    table = Format(fmt) is Format.table  # a table joins the lists; the other formats keep them

    def names(values: list[str], sep: str) -> str | list[str]:
        return sep.join(values) if table else list(values)

    rows = [
        {"name": names(v.names, ", "), "id": _id(v.id, fmt), "task": v.task,
         "episodes": len(v), "steps": v.manifest["steps"], "op": v.manifest["op"]["kind"],
         "parents": names([_label(index, p) for p in v.parents], " "),
         "created": v.manifest.get("created", "")[:19]}
        for v in versions
    ]
    rows += [{"name": names(b.names, ", "), "id": _id(b.id, fmt), "task": None,
              "episodes": None, "steps": None, "op": "BROKEN", "parents": names([], " "),
              "created": ""} for b in broken]
    emit_rows(rows, fmt, out)
    for b in broken:
        err_console.print(f"broken: {b.problem}")


def _id(node_id: str, fmt: str) -> str:
    """Short ids in a table (like git's), whole ones in data formats."""
    return short(node_id) if fmt == Format.table else node_id


def _label(index: dict[str, list[str]], node_id: str) -> str:
    """A version's or a policy's first name (``Store.name_index``), else its short id."""
    names = index.get(node_id)
    return names[0] if names else short(node_id)


@app.command()
def show(ref: Annotated[str, ref_argument("NAME")],
         curve: Annotated[bool, typer.Option(
             "--curve", help="A policy's learning curve as a table, one row per checkpoint "
             "scored (env steps, return, success, length, σ, KL, …; BC: one row per epoch).")
             ] = False,
         store: StoreOpt = None, fmt: FormatOpt = "table", out: OutOpt = None) -> None:
    """A version's manifest and stats, a policy's card, or a run's record (in that order of
    lookup: a name may be both a version's and a policy's)."""
    s = _open(store)
    kind, target = s.find(ref)
    if curve:
        if kind != "policy":
            raise InvalidData(f"--curve shows a policy's learning curve; {ref!r} is a {kind}")
        card = s.policies.get(target).card
        points = (card.get("selection") or {}).get("curve") or card.get("curve") or []
        if not points:
            raise InvalidData(f"policy {ref} has no learning curve in its card")
        first = [k for k in ("timesteps", "epoch") if k in points[0]]  # cards sort their keys
        points = [{k: p.get(k) for k in first + [k for k in p if k not in first]}
                  for p in points]
        emit_rows(points, fmt, out, title=f"policy {ref}: curve")
        return
    if fmt not in ("table", "json") or out is not None:
        raise InvalidData("show writes a table or JSON to the terminal; --out and the other "
                          "formats are for --curve")
    if kind == "version":
        v = s.get(target)
        record = {"kind": kind, "names": v.names, "manifest": v.manifest, "stats": s.stats(v)}
    elif kind == "policy":
        rec = s.policies.get(target)
        record = {"kind": kind, "names": list(rec.names), "card": rec.card}
    else:
        record = {"kind": kind, **s.run(target)}
    if fmt == "json":
        emit_record(record, "json")
        return
    for key in ("manifest", "stats", "card", "config"):
        if key in record:
            emit_record(record.pop(key), "table", title=f"{kind} {ref}: {key}")
    steps = record.pop("steps", None)
    emit_record(record, "table", title=f"{kind} {ref}")
    if steps:
        emit_rows(_step_rows(steps), "table", title="steps")


@app.command()
def log(ref: Annotated[str, ref_argument("NAME")],
        store: StoreOpt = None, fmt: FormatOpt = "table", out: OutOpt = None) -> None:
    """Lineage of a version or a policy back to its imports (datasets and policies, each with
    its operation); for a run, its steps in order."""
    s = _open(store)
    kind, target = s.find(ref)
    index = s.name_index()
    if kind == "run":
        emit_rows(_step_rows(s.run(target).get("steps", [])), fmt, out)
        return
    entries = s.log_of(target)
    from irpo_train.replay.registry import summary

    if fmt != Format.table:
        emit_rows([{**e, "params": json.dumps(e["params"], default=str)} for e in entries],
                  fmt, out)
        return
    rows = [{"depth": e["depth"], "kind": e["kind"], "name": ", ".join(n for n in e["names"] if n),
             "id": short(e["id"])[:8], "op": e["op"], "what": summary(e["op"], e["params"]),
             "parents": " ".join(_label(index, p) for p in e["parents"])} for e in entries]
    emit_rows(rows, fmt, out)




def _step_rows(steps: list[dict]) -> list[dict]:
    """A run's steps as rows: iteration, kind, name and output (``show`` and ``log`` of a run)."""
    return [{"iteration": st.get("iteration"), "kind": st.get("kind"), "name": st.get("name"),
             "output": st.get("output")} for st in steps]


@app.command()
def tag(ref: Annotated[str, ref_argument("TARGET")],
        name: str, fmt: CreatedFormatOpt = "table", store: StoreOpt = None) -> None:
    """Give a version, a policy or a run another name. Names are never moved."""
    kind, target = _open(store).tag_any(ref, name)
    if fmt == "json":
        emit_record({"kind": "name", "name": name, "names": kind, "id": target}, "json")
    else:
        console.print(f"{name} -> {kind} {target}")


@app.command()
def untag(name: str, store: StoreOpt = None) -> None:
    """Remove a tag (never a v-name, never a version's or policy's last name)."""
    kind, target = _open(store).untag(name)
    console.print(f"removed {name}" + (f" (it named {kind} {target})" if target
                                       else " (a damaged ref)"))


@app.command()
def runs(store: StoreOpt = None, fmt: FormatOpt = "table", out: OutOpt = None) -> None:
    """The store's cycle runs: state, task, steps done, and the command that resumes each."""
    emit_rows(_open(store).runs(), fmt, out)


@app.command()
def verify(store: StoreOpt = None) -> None:
    """Check the sha256 of every file against its manifest; names any bad file."""
    report = _open(store).verify()
    for p in report.problems:
        err_console.print(f"BAD {p}")
    if report.leftovers:
        err_console.print(f"{len(report.leftovers)} unreferenced files (left by a crash; `gc` "
                          "removes them)")
    if not report.ok:
        n = len(report.problems)
        err_console.print(f"error: verify found {n} problem{'s' if n != 1 else ''}")
        raise typer.Exit(10)
    console.print(f"ok: {report.checked} versions and segments verified")


@app.command()
def gc(
    store: StoreOpt = None,
    drop_cache: Annotated[bool, typer.Option(help="Also drop every derived Arrow copy.")] = False,
    grace: Annotated[float, typer.Option(
        help="On object storage: delete an unreferenced object only once it is this many "
             "days old (a writer elsewhere may be about to name it).", min=0)] = 7.0,
) -> None:
    """Remove files no version references (left by a crash or an interrupted write)."""
    result = _open(store).gc(drop_cache=drop_cache, grace=grace * 86400)
    for r in result.removed:
        console.print(f"removed {r}")
    for link in result.symlinks:
        err_console.print(f"left alone: {link} is a symlink (the store never follows one)")
    for m in result.moved:
        console.print(f"set aside (damaged): {m}")
    console.print(f"{len(result.removed)} files removed")


# -- import / export ----------------------------------------------------------------------


@import_app.command("minari")
def import_minari(dataset: str, name: NameOpt = None, card: CardOpt = None, task: TaskOpt = None,
                  allow_nan: AllowNanOpt = False, fmt: CreatedFormatOpt = "table",
                  store: StoreOpt = None) -> None:
    """A local Minari dataset, by id (ns/name-vN) or by path (either backend)."""
    _created(_open(store).import_minari(dataset, task=task, name=name, allow_nan=allow_nan),
             fmt)


@import_app.command("d4rl")
def import_d4rl(file: Path, name: NameOpt = None, card: CardOpt = None, task: TaskOpt = None,
                allow_nan: AllowNanOpt = False, fmt: CreatedFormatOpt = "table",
                store: StoreOpt = None) -> None:
    """A D4RL flat-array HDF5 file (observations, actions, rewards, terminals, timeouts)."""
    v = _open(store).import_d4rl(file, task=task, name=name, allow_nan=allow_nan)
    _created(v, fmt)
    for dataset, why in v.manifest["op"]["params"].get("skipped", {}).items():
        err_console.print(f"not imported: {dataset} ({why})")


@import_app.command("parquet")
def import_parquet(folder: Path, name: NameOpt = None, card: CardOpt = None, task: TaskOpt = None,
                   allow_nan: AllowNanOpt = False, fmt: CreatedFormatOpt = "table",
                   store: StoreOpt = None) -> None:
    """A folder written by `export parquet` (steps.parquet + episodes.parquet)."""
    _created(_open(store).import_parquet(folder, task=task, name=name, allow_nan=allow_nan),
             fmt)


@export_app.command("minari")
def export_minari(
    version: str,
    dataset_id: Annotated[str, typer.Option("--id", help="Minari id, e.g. mine/cheetah-v0.")],
    fmt: Annotated[str, typer.Option("--format", help="Minari backend: arrow or hdf5.")] = "arrow",
    overwrite: Annotated[bool, typer.Option(
        "--overwrite", help="Replace a Minari dataset of that id (else it is refused).")] = False,
    drop_extra: Annotated[bool, typer.Option(
        "--drop-extra", help="Export without the step columns a Minari dataset cannot hold "
        "(else such a version is refused, naming them).")] = False,
    store: StoreOpt = None,
) -> None:
    """A Minari dataset that minari.load_dataset reads back bit-exactly."""
    path = _open(store).export_minari(version, dataset_id, backend=fmt, overwrite=overwrite,
                                      drop_extra=drop_extra)
    console.print(f"exported {version} as {dataset_id} ({fmt}) at {path}")


@export_app.command("policy")
def export_policy(
    policy: Annotated[str, typer.Argument(help="The policy: name, id or prefix.",
                                          metavar="POLICY", show_default=False)],
    out: Annotated[Path, typer.Argument(help="OUT.zip (Stable-Baselines3), or a folder with "
                                        "--weights-only.", metavar="OUT", show_default=False)],
    weights_only: Annotated[bool, typer.Option(
        "--weights-only", help="A folder of the policy's own files (weights, recipe, card; no "
        "pickle), which `eval --policy FOLDER` reads.")] = False,
    overwrite: Annotated[bool, typer.Option(
        "--overwrite", help="Replace OUT (and OUT.zip.card.json); for a folder, write the "
        "policy's files into it, keeping other files there.")] = False,
    card: CardOpt = None,
    store: StoreOpt = None,
) -> None:
    """A policy for other tools: a zip that Stable-Baselines3 loads with PPO.load (its predict
    takes FlattenObservation's vector of the env's observation), with the card beside it as
    OUT.zip.card.json; or, with --weights-only, the policy's own files."""
    from irpo_train.report.export import export_sb3, export_weights, load_policy

    s = _open(store)
    loaded = load_policy(policy, s)
    target = s.refuse_inside(out, "export")
    path = (export_weights if weights_only else export_sb3)(loaded, target, overwrite=overwrite)
    console.print(f"wrote {path} (policy {loaded.card['id'][:12]}, task {loaded.task}, env "
                  f"{loaded.env_id})")


@export_app.command("parquet")
def export_parquet(
    version: str,
    folder: Path,
    overwrite: Annotated[bool, typer.Option(
        "--overwrite", help="Write into a folder that is not empty: its steps.parquet and "
        "episodes.parquet are replaced, other files kept (else it is refused).")] = False,
    store: StoreOpt = None,
) -> None:
    """steps.parquet and episodes.parquet, readable by pandas, DuckDB and Spark; a new or empty
    FOLDER is written whole or not at all."""
    for p in _open(store).export_parquet(version, folder, overwrite=overwrite):
        err_console.print(f"wrote {p}")


# -- boost, SQL, stats ----------------------------------------------------------------------


@app.command()
def boost(
    base: str,
    new: str,
    f: Annotated[str | None, typer.Option(
        "--f", help="Indicator: neg_length, return, neg_smoothness, none, or 'sql: <expr>' "
                    "(default: the task card's).")] = None,
    key: Annotated[str | None, typer.Option(
        "--key", help="goal: per goal cell; none: the whole set as one cell.")] = None,
    name: NameOpt = None,
    fmt: CreatedFormatOpt = "table",
    store: StoreOpt = None,
) -> None:
    """BASE ↑_f NEW: per goal cell keep the best trajectories by f (paper §4.2); no steps copied."""
    v = _open(store).boost(base, new, f=f, key=key, name=name)
    p = v.manifest["op"]["params"]
    _created(v, fmt)
    if fmt == "table":
        console.print(f"f={p['f']} key={p['key']}: kept {p['kept']}, replaced "
                      f"{p['replaced']}, added {p['added']}")


@app.command(name="filter")
def filter_(
    version: Annotated[str, typer.Argument(help="The version: name, id or prefix.",
                                           metavar="VERSION", show_default=False)],
    where: Annotated[str, typer.Option(
        "--where", help="A predicate over the episodes, as in sql: \"success AND length < 40\", "
        "\"goal_key IN (1, 2)\", '\"return\" > -30'.", show_default=False)],
    order_by: Annotated[str | None, typer.Option(
        "--order-by", help="Order of the kept episodes, as in sql: \"length DESC\" "
        "(default: VERSION's own).", show_default=False)] = None,
    limit: Annotated[int | None, typer.Option(
        "--limit", min=1, help="Keep at most this many (the first, in that order).",
        show_default=False)] = None,
    timeout: Annotated[float, typer.Option(
        "--timeout", help="Seconds before the predicate is stopped.")] = 60.0,
    memory_limit: Annotated[str, typer.Option(
        "--memory-limit", help="DuckDB's memory for the predicate.")] = "2GB",
    name: NameOpt = None,
    fmt: CreatedFormatOpt = "table",
    store: StoreOpt = None,
) -> None:
    """A subset as a version: the episodes of VERSION for which --where holds (σ_P), over the
    same segments (no steps copied), with the predicate in its lineage.

    The predicate reads VERSION's episodes table only (columns as in `sql "SELECT * FROM
    v1.episodes"`), in the query sandbox and within --timeout and --memory-limit. A filter
    that keeps nothing, or keeps every episode in order, is refused.
    """
    from irpo_data.base.sandbox import QueryLimits

    limits = QueryLimits(timeout_s=timeout, memory_limit=memory_limit)
    v = _open(store).filter(version, where, order_by=order_by, limit=limit, name=name,
                            limits=limits)
    _created(v, fmt)
    p = v.manifest["op"]["params"]
    if fmt == "table":
        console.print(f"kept {p['kept']} of {p['of']} episodes")


@app.command()
def relabel(
    play: Annotated[str, typer.Argument(help="The play version: name, id or prefix.",
                                        metavar="PLAY", show_default=False)],
    card: CardOpt = None,
    task: Annotated[str | None, typer.Option(
        "--task", help="PLAY's task, whose success rule judges the segments; another task is "
        "refused. (default: PLAY's)", show_default=False)] = None,
    name: NameOpt = None,
    fmt: CreatedFormatOpt = "table",
    store: StoreOpt = None,
) -> None:
    """Play data -> goal demonstrations: a segment from a start state (the card's relabel
    section) to the first step whose success window satisfies a grid cell is that cell's demo.

    One demo per cell (the shortest); segments are turned to the task's start heading; each
    demo's source is relabel:<PLAY id>. Needs no simulator: only PLAY's stored observations.
    """
    from irpo_cli.output import lazy_bar

    s = _open(store)
    source = s.get(play)
    with lazy_bar("relabel", len(source), "play episodes") as b:
        v, report = s.relabel(source, task=task, name=name,
                              progress=lambda done, _total: b.update(done))
    err_console.print(f"{report.play_episodes} play episodes, {report.play_hours:.2f} h "
                      f"({report.play_steps} steps): {report.starts} starts, "
                      f"{report.segments} segments, {report.demos} cells "
                      f"({report.demos_per_hour:.1f} demos per hour of play)")
    if v is None and fmt == "json":
        emit_record({"kind": "version", "id": None, "written": False,
                     "reason": "no segment reaches a goal cell"}, "json")
    elif v is None:
        console.print("no segment reaches a goal cell: nothing written")
    else:
        _created(v, fmt)


@app.command()
def sql(
    query: str,
    fmt: FormatOpt = "table",
    out: OutOpt = None,
    timeout: Annotated[float, typer.Option(
        "--timeout", help="Seconds before the query is stopped.")] = 60.0,
    memory_limit: Annotated[str, typer.Option(
        "--memory-limit", help="DuckDB's memory for the query, and the most its result may "
        "hold (nothing spills to disk).")] = "2GB",
    store: StoreOpt = None,
) -> None:
    """Read-only SQL: each version name is a schema with its episodes and steps
    (v3.episodes, v3.steps); and the store's tables: versions, lineage (parent -> child),
    names (every name of every version and policy), sources (a source such as policy:ID with
    the name of what it names),
    policies (their cards), evals (every evaluation kept) and runs (the cycles).

    One SELECT; it reads the store and nothing else. A query past --timeout or --memory-limit
    is stopped with one line; Ctrl-C stops it at once.
    """
    from irpo_data.base.sandbox import QueryLimits

    limits = QueryLimits(timeout_s=timeout, memory_limit=memory_limit)
    s = _open(store)
    if out is not None:
        s.refuse_inside(out, "query result")
    def warn(line: str) -> None:
        err_console.print(f"warning: {line}")

    if Format(fmt) is Format.table:  # the first rows only, with no Arrow (a faster start)
        emit_preview(s.sql_preview(query, TABLE_ROWS, limits, warn=warn), out)
    else:
        emit_table(s.sql(query, limits, warn=warn), fmt, out)


@app.command()
def stats(version: str, fmt: FormatOpt = "table", out: OutOpt = None,
          store: StoreOpt = None) -> None:
    """Quantity, length/return/smoothness mean ± std, success rate, coverage of the grid."""
    s = _open(store)
    v = s.get(version)
    emit_record(s.stats(v), fmt, out, title=f"stats of {v.label}")


@app.command()
def diff(a: str, b: str,
         f: Annotated[str | None, typer.Option(
             "--f", help="Indicator whose mean is compared: neg_length, return, neg_smoothness, "
             "none or 'sql: <expr>'. (default: the task card's)", show_default=False)] = None,
         cells: Annotated[bool, typer.Option(
             "--cells", help="List every cell: its change, episodes and mean f on both sides.")
             ] = False,
         fmt: FormatOpt = "table", out: OutOpt = None, store: StoreOpt = None) -> None:
    """Compare two versions in cells and in episodes: cells added, removed, replaced, kept;
    episodes added, removed, kept; mean f before/after.

    A cell is a goal cell of the task's grid (a task without one has one cell); a cell is
    replaced when both versions have it with other episodes. Episodes are matched by
    episode_uid. --cells lists the cells."""
    s = _open(store)
    if cells:
        emit_table(s.diff_cells(a, b, f=f), fmt, out)
    else:
        emit_record(s.diff(a, b, f=f), fmt, out, title=f"{a} -> {b}")


@plot_app.command("coverage")
def plot_coverage(version: str, out: PngOpt = Path("coverage.png"),
                  store: StoreOpt = None) -> None:
    """Covered cells over the grid, shaded by mean demo length (paper Fig. 10)."""
    err_console.print(f"wrote {_open(store).plot_coverage(version, out)}")


@plot_app.command("returns")
def plot_returns(versions: list[str],
                 out: PngOpt = Path("returns.png"),
                 store: StoreOpt = None) -> None:
    """The episodes' returns of each version side by side (the figure of a task of one cell,
    measured by its return)."""
    err_console.print(f"wrote {_open(store).plot_returns(versions, out)}")


@plot_app.command("difficulty")
def plot_difficulty(versions: list[str],
                    out: PngOpt = Path("difficulty.png"),
                    store: StoreOpt = None) -> None:
    """Histogram of the versions' goals over goal difficulty (paper Eq. 11, Fig. 3a)."""
    err_console.print(f"wrote {_open(store).plot_difficulty(versions, out)}")


@plot_app.command("curves")
def plot_curves(policies: Annotated[list[str], typer.Argument(
                    help="PPO policies (names, ids or id prefixes) drawn side by side.")],
                out: PngOpt = Path("curves.png"),
                store: StoreOpt = None) -> None:
    """PPO learning curves: success, return, length, σ, |μ|, KL to π_ref, λ, entropy and the
    explained variance of V(s) at every scored checkpoint (train ppo --select-every N)."""
    from irpo_data.views.plots import plot_policy_curves

    err_console.print(f"wrote {plot_policy_curves(_open(store), policies, out)}")


def main() -> None:
    """Entry point (library errors are mapped in :class:`_Group`)."""
    interrupts.install()
    try:
        app()
    except (KeyboardInterrupt, BrokenPipeError) as stop:  # outside a command (start-up, exit)
        sys.exit(_stopped(stop))


def _stopped(stop: KeyboardInterrupt | BrokenPipeError) -> int:
    """The exit code of a command stopped from outside, in :class:`_Group` or around it: Ctrl-C
    is one line on stderr and 130 (typer's own would say nothing); stdout's reader leaving
    (``irpo-data show v1 | head -1``) is a quiet success, as for ``cat``."""
    if isinstance(stop, BrokenPipeError):
        silence_stdout()
        return 0
    sys.stderr.write("interrupted; committed versions are unchanged (`irpo-data gc` tidies)\n")
    return 130


def _more_commands() -> dict:
    """The training, card and reproduce commands, as click commands (:class:`_Group` adds them
    lazily)."""
    from irpo_cli import card_cmds, reproduce_cmd, sweep_cmd, train_cmds

    more = typer.Typer()
    train_cmds.register(more)
    card_cmds.register(more)
    more.command()(reproduce_cmd.reproduce)
    more.command()(sweep_cmd.sweep)
    return typer.main.get_group(more).commands

if __name__ == "__main__":
    main()
