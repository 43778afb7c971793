"""The benchmark run: generators x refiners on held-out problems, one row per sample.

``bench run`` draws M held-out instances (the test seed stream), samples K candidates per
instance from each generator, refines each with each refiner (the identity refiner always
included, so the raw candidates go through the same path), and writes one row per
(model seed, instance, generator, refiner, sample) to ``results/<run-id>/results.parquet``
with a manifest. Work is written in parts as it finishes (atomically), so a killed run
resumes with ``--resume RUN`` without redoing finished parts. Every table, leaderboard and
plot is derived from the rows (:mod:`bench.reporting`).

Besides the refiner's outcome, each row carries what the candidate cost to draw
(``sample_time_s``: the generator's wall time for its instance over K) and its violation before
refinement per constraint family (``v_before:FAMILY``, summing to ``v_before``).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench import seeds
from bench.errors import (
    BenchError,
)
from bench.generator import Generator
from bench.io import (
    check_new_folder,
    make_folder,
    write_table_atomic,
    writing_folder,
)
from bench.problem import Problem
from bench.provenance import git_commit, library_versions, machine_info
from bench.running import drawing, plan, store
from bench.running.config import (
    MANIFEST,
    RESULTS,
    Manifest,
    RunConfig,
    RunSession,
    run_refiners,
)
from bench.running.execution import ExecutionSettings
from bench.running.supervision import Skip, open_workers
from bench.running.tasks import RefineJob, failed_part, refine_part


class RunEvents:
    """What a run tells its caller as it goes, one method per kind of news; each does nothing
    unless a subclass says otherwise (``bench run`` draws its bars and prints its warnings
    from them)."""

    def started(self, manifest: Manifest, run_dir: Path) -> None:
        """Names, settings and the run folder are checked and the folder is made: from here an
        interrupted run has a folder to resume."""

    def drew(self, label: str, drawn: int, to_draw: int) -> None:
        """``drawn`` of the ``to_draw`` instances have their candidates; ``label`` names the
        generator and model seed drawing now."""

    def refined(self, done: int, total: int) -> None:
        """``done`` of the run's ``total`` rows are refined (those on disk already counted)."""

    def warning(self, message: str) -> None:
        """Something the user should know that does not stop the run, in one line."""


def run(config: RunConfig, execution: ExecutionSettings, command: str = "",
        resume_dir: Path | None = None, events: RunEvents | None = None) -> Path:
    """Run (or resume) the benchmark; returns the run directory. ``events`` hears how it goes.

    Everything a user can get wrong is checked before a folder is made or a worker starts:
    names, settings, sizes, each refiner's solver (built once here), the output folder, and
    the Dask scheduler (reached first). A resume works in the folder the run was started from
    (its manifest's ``cwd``), so that relative paths in its settings name the same files
    whichever folder the resuming command is given in."""
    events = events or RunEvents()
    if resume_dir is None:
        return _run(config, execution, command, None, events)
    resume_dir = resume_dir.absolute()
    manifest = store.read_manifest(resume_dir)
    with contextlib.chdir(_start_folder(manifest, events.warning)):
        return _run(config, execution, command, (resume_dir, manifest), events)


def _start_folder(manifest: Manifest, warn: Callable[[str], None]) -> Path:
    """Where a resumed run reads its settings' relative paths: the folder it was started from
    when the manifest names one that exists, else the current one (with a warning when the
    named one is gone: the run folder was moved to another machine, say)."""
    here = Path.cwd()
    if manifest.cwd is None or Path(manifest.cwd) == here:
        return here
    if not Path(manifest.cwd).is_dir():
        warn(f"the folder this run was started from ({manifest.cwd}) is not here; relative "
             f"paths in its settings are read from {here}")
        return here
    warn(f"resuming in {manifest.cwd}, the folder the run was started from: relative paths "
         "in its settings are read from there")
    return Path(manifest.cwd)


def _run(config: RunConfig, execution: ExecutionSettings, command: str,
         resuming: tuple[Path, Manifest] | None, events: RunEvents) -> Path:
    """:func:`run` in the folder it works in; ``resuming``: the run's folder and manifest.
    The stages of a :class:`Run` in turn: plan, then in its folder draw and refine, then
    merge."""
    the_run = Run.plan(config, command, resuming, events)
    with writing_folder(the_run.run_dir, "--out"), open_workers(execution) as workers:
        if not the_run.open():
            return the_run.run_dir
        started = time.perf_counter()
        try:
            the_run.refine(the_run.draw(), workers)
        except BaseException:  # interrupted (Ctrl-C, SIGTERM) or failed: its time is kept
            the_run.end_session(time.perf_counter() - started)
            raise
    the_run.merge(time.perf_counter() - started)
    return the_run.run_dir


@dataclass
class Run:
    """One benchmark run, in stages: :meth:`plan` checks everything a user can get wrong and
    makes the manifest (nothing written yet); in the run's folder :meth:`open` starts a session,
    :meth:`draw` samples (or reads back) every generator's candidates and :meth:`refine`
    refines every part not on disk; :meth:`merge` writes the rows and finishes the manifest."""

    config: RunConfig
    problem: Problem
    generators: dict[str, list[Generator]]
    refiner_settings: dict[str, Any]
    run_dir: Path
    manifest: Manifest
    resuming: bool
    events: RunEvents
    session: RunSession | None = None

    @classmethod
    def plan(cls, config: RunConfig, command: str, resuming: tuple[Path, Manifest] | None,
             events: RunEvents) -> Run:
        from bench.registry import user_problem

        config = config.model_copy(update={"refiners": run_refiners(config.refiners)})
        problem = user_problem(config.problem, config.problem_settings)
        seeds.held_out_params(problem, config.seed, 1, config.split)  # a sampler's mistake: now
        plan.check_named_settings(config)
        generators, skipped = plan.ready_generators(config, problem)
        plan.check_size(config, problem, sum(len(per_seed) for per_seed in generators.values()))
        refiners = plan.checked_refiners(config, problem)
        plugins = {"generator": plan.generator_records(config, problem, generators),
                   "refiner": {name: plan.refiner_record(name, refiner, problem)
                               for name, refiner in refiners.items()}}
        refiner_settings = {name: refiner.settings.model_dump(mode="json")
                            for name, refiner in refiners.items()}
        if resuming is not None:
            run_dir, manifest = resuming
            if not manifest.plugins:  # a run that predates the records gets them now
                manifest.plugins = plugins
        else:
            run_id = config.run_id or (datetime.now().strftime("%Y%m%d-%H%M%S")
                                       + f"-{problem.name}")
            run_dir = Path(config.out) / run_id
            if run_dir.exists():
                raise _folder_exists(run_dir)
            check_new_folder(run_dir, "--out")
            manifest = Manifest(config=config, run_id=run_id, command=command,
                                generators=list(generators), skipped_generators=skipped,
                                versions=library_versions(plan.libraries(plugins)),
                                machine=machine_info(), plugins=plugins,
                                git_commit=git_commit(), cwd=str(Path.cwd()),
                                started=datetime.now(UTC).isoformat(timespec="seconds"))
        return cls(config, problem, generators, refiner_settings, run_dir, manifest,
                   resuming is not None, events)

    def keys(self) -> list[store.PartKey]:
        """Every part of the run: (model seed, generator, refiner, instance)."""
        c = self.config
        return [(ms, name, refiner, i) for name, per_seed in self.generators.items()
                for ms in c.model_seeds[:len(per_seed)]
                for refiner in c.refiners or [] for i in range(c.problems)]

    def open(self) -> bool:
        """Start a session in the run's folder (held); False when there is nothing to do (a
        finished run resumed whole)."""
        run_dir, manifest = self.run_dir, self.manifest
        if not self.resuming and (run_dir / MANIFEST).exists():  # made since the check
            raise _folder_exists(run_dir)
        if self.resuming and manifest.finished and self.whole():
            self.events.warning(f"run {manifest.run_id} finished at {manifest.finished}: "
                                "nothing to resume")
            return False
        make_folder(run_dir / "parts")
        make_folder(run_dir / "candidates")
        self.session = RunSession(started=datetime.now(UTC).isoformat(timespec="seconds"),
                                  git_commit=git_commit())
        manifest.sessions.append(self.session)
        store.write_manifest(run_dir, manifest)
        self.events.started(manifest, run_dir)
        return True

    def whole(self) -> bool:
        """Whether the merged rows, every part and every generator's candidates are on disk
        and read back (a finished run resumed again is left as it is; one with any of them
        deleted or damaged is completed)."""
        keys, c, parts = self.keys(), self.config, self.run_dir / "parts"
        return (store.rows_on_disk(self.run_dir / RESULTS) == len(keys) * c.per_problem
                and all(store.part_fault(parts / store.part_name(*k), c.per_problem) == ""
                        for k in keys)
                and all(store.stored_candidates(self.run_dir, self.problem, c, ms, name,
                                                lambda _: None) is not None
                        for ms, name in {(k[0], k[1]) for k in keys}))

    def draw(self) -> drawing.Drawing:
        """Draw (or read back) every generator's candidates, each model seed's in turn."""
        config, problem, run_dir, warn = self.config, self.problem, self.run_dir, \
            self.events.warning
        y = seeds.held_out_params(problem, config.seed, config.problems, config.split)
        bad_params = {i: why for i in range(config.problems)
                      if (why := seeds.non_finite_params(problem, y[i]))}
        if bad_params:  # the problem's fault, said once: no generator samples them, none solves
            shown = (", ".join(map(str, sorted(bad_params)[:10]))
                     + (", ..." * (len(bad_params) > 10)))
            warn(f"the sample_params of problem '{problem.name}' drew non-finite parameters for "
                 f"{len(bad_params)} of {config.problems} instances ({shown}): no generator "
                 "samples and no refiner solves them; their rows say so and the tables leave "
                 "them out")
        keys = self.keys()
        store.drop_unreadable_parts(run_dir, keys, config.per_problem, warn)
        pairs = [(ms, name, gen) for name, per_seed in self.generators.items()
                 for ms, gen in zip(config.model_seeds, per_seed, strict=False)]
        # read first, so the drawing bar counts what is drawn: a stored file that does not read
        # back is drawn again, and counted
        stored = {(ms, name): store.stored_candidates(run_dir, problem, config, ms, name, warn)
                  for ms, name, _ in pairs}
        to_draw = config.problems * sum(got is None for got in stored.values())
        counted = 0

        def drew(label: str, instances: int) -> None:
            nonlocal counted
            counted += instances
            self.events.drew(label, counted, to_draw)

        drawn = {(ms, name): stored[ms, name] or drawing.candidates(
            run_dir, problem, gen, y, config, ms, name, keys, warn,
            lambda n, label=f"{name} (model seed {ms})": drew(label, n), bad_params)
            for ms, name, gen in pairs}
        for (ms, name), got in drawn.items():  # said here, not only in the rows
            if got.failures:
                first = got.failures[min(got.failures)]
                warn(f"generator '{name}' (model seed {ms}) failed on {len(got.failures)} of "
                     f"{config.problems} problems, whose rows are errors; first: {first}")
        return drawing.Drawing(y, bad_params, drawn)

    def refine(self, drawn_candidates: drawing.Drawing, workers: Any) -> None:
        """Refine every part not yet on disk: on the workers, or here for an instance whose
        generator failed or whose parameters are not finite (its rows say so)."""
        config, problem, run_dir = self.config, self.problem, self.run_dir
        y, drawn, bad_params = (drawn_candidates.y, drawn_candidates.drawn,
                                drawn_candidates.bad_params)
        keys = self.keys()
        # Problem by problem: each problem's parts of every generator, seed and refiner in turn
        # (a stable sort keeps the config's order within a problem), so the progress bar's
        # rate, and its ETA, mixes every pair from the start rather than the slowest first
        todo = sorted((k for k in keys if not (run_dir / "parts" / store.part_name(*k)).exists()),
                      key=lambda k: k[3])
        total = len(keys) * config.per_problem
        done = (len(keys) - len(todo)) * config.per_problem
        self.events.refined(done, total)
        problem_settings = problem.settings.model_dump(mode="json")

        def job(key: store.PartKey) -> RefineJob:
            ms, name, refiner, i = key
            return RefineJob(problem=problem.name, problem_settings=problem_settings,
                             refiner=refiner, refiner_settings=self.refiner_settings[refiner],
                             grace=config.time_limit_grace_s, instance=i, generator=name,
                             seed=config.seed, model_seed=ms)

        def task(key: store.PartKey,
                 skip: Skip) -> tuple[Callable[..., dict[str, Any]], tuple[Any, ...]]:
            ms, name, _, i = key
            return refine_part, (job(key), y[i], drawn[ms, name].x[i], skip)

        def write_part(key: store.PartKey, result: dict[str, Any]) -> None:
            nonlocal done
            ms, name, _, i = key
            table = store.part_table(run_dir.name, problem, key, y[i], drawn[ms, name].x[i],
                                     result["rows"],
                                     drawn[ms, name].seconds[i] / config.per_problem)
            write_table_atomic(run_dir / "parts" / store.part_name(*key), table)
            done += config.per_problem
            self.events.refined(done, total)

        for key in [k for k in todo if k[3] in drawn[k[0], k[1]].failures or k[3] in bad_params]:
            ms, name, _, i = key
            write_part(key, failed_part(job(key), drawn[ms, name].x[i],
                                        bad_params.get(i) or drawn[ms, name].failures[i]))
        todo = [k for k in todo
                if k[3] not in drawn[k[0], k[1]].failures and k[3] not in bad_params]
        if todo:
            workers.run(todo, task, write_part, margin=config.time_limit_grace_s)

    def merge(self, wall_s: float) -> None:
        """Every part's rows into the run's results; the session and the manifest finished."""
        self.manifest.rows = store.merge(self.run_dir, self.keys())
        self.manifest.finished = datetime.now(UTC).isoformat(timespec="seconds")
        assert self.session is not None
        self.session.finished = True
        self.end_session(wall_s)

    def end_session(self, wall_s: float) -> None:
        assert self.session is not None
        self.session.wall_s = wall_s
        self.manifest.wall_s += wall_s
        store.write_manifest(self.run_dir, self.manifest)


def _folder_exists(run_dir: Path) -> BenchError:
    return BenchError(f"run folder {run_dir} exists; pass --resume {run_dir} or another "
                      "--run-id")
