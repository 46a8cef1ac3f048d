"""The parsers of `dpsac sweep | report | reproduce | study`: their options and help, apart from the command line's
skeleton in cli.py."""

from __future__ import annotations

from pathlib import Path
from typing import Any, get_args

from dpsac.config import ALGOS, IMPLS, Device


def add_sweep_parser(sub: Any) -> None:
    from dpsac.sweep import BACKENDS, PRESETS

    sw = sub.add_parser(
        "sweep",
        help="train the grid algorithms x tasks x seeds (x variants); rerun the same command to resume it",
        description="Train every run of the grid, each in a process of its own (or, with --population N, N seeds "
        "of a configuration together in one). Rerun the same command to go on: runs that are done are skipped, "
        "unfinished ones resume from their checkpoints.",
    )
    _add_grid_arguments(sw.add_argument_group("the grid"), PRESETS)
    _add_backend_arguments(sw.add_argument_group("where the runs run"), BACKENDS)
    _add_slurm_arguments(sw.add_argument_group("slurm (--backend slurm)"))
    look = sw.add_argument_group("looking, without training")
    look.add_argument(
        "--status",
        type=Path,
        metavar="DIR",
        help="list every run under DIR (done, running, interrupted, failed or pending) with its last evaluation",
    )
    look.add_argument("--dry-run", action="store_true", help="say what each run of the grid would do, train nothing")


def _add_grid_arguments(grid: Any, presets: Any) -> None:
    grid.add_argument("--algos", nargs="+", choices=ALGOS, metavar="ALGO", help="algorithms, of: dpsac sac td3")
    grid.add_argument("--envs", nargs="+", metavar="ENV", help="Gymnasium task ids, e.g. Hopper-v5 Walker2d-v5")
    grid.add_argument("--seeds", nargs="+", type=int, metavar="N", help="seeds, e.g. 0 1 2")
    grid.add_argument(
        "--preset",
        choices=list(presets),
        help="paper: dpsac sac td3 x Ant/HalfCheetah/Hopper/Walker2d-v5 x seeds 0-4 with Table 1's settings; "
        "--algos, --envs or --seeds given replace that axis",
    )
    grid.add_argument(
        "--impls",
        nargs="+",
        choices=IMPLS,
        default=["dpsac"],
        metavar="IMPL",
        help="who trains each run, of: dpsac sb3 (default: dpsac). sb3: Stable-Baselines3's sac or td3 at the same "
        "settings, evaluated by dpsac's protocol under the label sb3-<algo>, for parity checks "
        "(pip install 'dpsac[bench]')",
    )
    grid.add_argument("--out", default="runs", help="root of the run directories (default: runs)")
    grid.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a configuration value for every run, by its name in `dpsac train --help` (total_steps or "
        "total-steps), e.g. --set total_steps=200000 --set select=max-logp; repeatable",
    )
    grid.add_argument(
        "--variants",
        nargs="+",
        default=[],
        metavar="NAME=KEY=VALUE,...",
        help="an ablation axis: each variant, with its overrides, is its own label in <out>/<env>/<label>/seed_<k> "
        "(NAME, or <algo>-NAME with several algos), e.g. min=select=min-logp max=select=max-logp; a variant "
        "giving algo=ALGO (one of --algos) runs under that algorithm alone, labelled NAME, e.g. --algos sac dpsac "
        "--variants sac=algo=sac maxlogp=algo=dpsac,select=max-logp",
    )


def _add_backend_arguments(where: Any, backends: Any) -> None:
    where.add_argument(
        "--backend",
        choices=backends,
        default="local",
        help="local: worker processes on this machine (default); ray: one Ray task per run (pip install "
        "'dpsac[ray]'); slurm: one Slurm job per run, as a job array (pip install 'dpsac[slurm]')",
    )
    where.add_argument(
        "--workers",
        type=int,
        help="local: runs (or populations) at once (default: usable cores / --cpus-per-run)",
    )
    where.add_argument(
        "--cpus-per-run",
        type=int,
        default=1,
        help="cores and XLA threads of each run; local workers are pinned to their cores (default: 1)",
    )
    where.add_argument(
        "--gpus-per-run",
        type=float,
        default=0.0,
        help="ray: GPUs per run, fractions too; slurm: whole GPUs per job (default: 0)",
    )
    where.add_argument(
        "--population",
        type=int,
        default=1,
        metavar="N",
        help="train the seeds of each configuration (same task, algo/label and overrides) N at a time as one "
        "population in one worker process or Ray task, their networks stacked as in `dpsac train --seeds`; each "
        "seed still writes its own run directory, and --cpus-per-run and --gpus-per-run are per population. On "
        "CPU one run per core (1, the default) is usually fastest; on a GPU a population batches the seeds' "
        "updates into one call, so a few processes keep it busy",
    )
    where.add_argument(
        "--address",
        help="ray: the cluster to join, e.g. auto or HOST:6379 (default: start a private Ray on 127.0.0.1)",
    )


def _add_slurm_arguments(sl: Any, wait: bool = True) -> None:
    sl.add_argument("--slurm-partition", metavar="NAME", help="the partition of the jobs (default: Slurm's default)")
    sl.add_argument(
        "--slurm-time",
        metavar="TIME",
        help="each job's time limit in Slurm's --time formats, e.g. 90 (minutes), 12:00:00, 1-12 (default: "
        "1-00:00:00); a job near its limit checkpoints its runs and requeues itself",
    )
    sl.add_argument("--slurm-mem", metavar="SIZE", help="memory per job, e.g. 8G (default: the partition's)")
    sl.add_argument(
        "--slurm-array-parallelism", type=int, metavar="N", help="at most N jobs of the array at once (default: all)"
    )
    sl.add_argument(
        "--slurm-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other sbatch option, without its dashes, e.g. --slurm-option qos=high --slurm-option account=rl",
    )
    if not wait:
        return
    sl.add_argument(
        "--wait",
        action="store_true",
        help="wait for the jobs to end and report each run (default: return once submitted)",
    )


def add_study_parser(sub: Any) -> None:
    st = sub.add_parser(
        "study",
        help="a pre-registered comparison from its plan file: check it, write its page, follow its runs",
        description="A plan file (TOML) fixes a study's tasks, labels, seeds, budget, code commit, scores, "
        "statistics and verdict rule before any run; see docs/experiments.md (Pre-registered studies).",
    )
    st.add_argument(
        "action",
        choices=["check", "plan", "run", "status", "report"],
        help="check: validate the plan and print what "
        "it runs and costs; plan: write its plan.md, to commit before the first run; run: train every run not "
        "done from a clone of the plan's commit outside the work tree, committing each finished run's records "
        "(rerun to go on); status: each "
        "run's state and step, what is left and how long it will take; report: the verdicts by the plan's rule, "
        "from the committed records alone, once every run is done",
    )
    st.add_argument("plan", type=Path, help="the plan file, e.g. docs/study/walker2d-1m/plan.toml")
    st.add_argument(
        "--rates-from",
        type=Path,
        nargs="+",
        default=[Path("docs")],
        metavar="DIR",
        help="where the finished runs whose training rates estimate the cost are (default: docs)",
    )
    st.add_argument(
        "--out",
        type=Path,
        help="plan: the page to write (default: plan.md beside the plan file); report: the directory of the "
        "results page (default: report/ beside the plan file)",
    )
    st.add_argument("--interim", action="store_true", help="report before every run is done, every page saying so")
    st.add_argument(
        "--readme",
        type=Path,
        metavar="FILE",
        help="report: also write the verdicts' block into FILE (a landing page), between the lines "
        "'<!-- PLAN: dpsac study report --readme writes from here -->' and '<!-- to here -->'",
    )
    st.add_argument(
        "--python",
        type=Path,
        help="run: train with this interpreter's environment, the clone's source first on its path, instead of "
        "the clone's own environment made from its lock (default)",
    )
    st.add_argument("--dry-run", action="store_true", help="run: the checks and what each run would do, no training")
    st.add_argument(
        "--backend",
        choices=["local", "slurm", "ray"],
        default="local",
        help="run: where the runs train, as dpsac sweep's --backend (default: local, the plan's workers on this "
        "machine); slurm waits for its jobs, so that each finished run's records are committed",
    )
    st.add_argument("--address", help="run, ray: the cluster to join, as dpsac sweep's --address")
    _add_slurm_arguments(st.add_argument_group("run, slurm (--backend slurm): as dpsac sweep's"), wait=False)
    st.add_argument("--no-figures", dest="figures", action="store_false", help="report: tables and summary.json only")


def add_report_parser(sub: Any) -> None:
    from dpsac.report import DEFAULT_BUDGETS

    rp = sub.add_parser(
        "report",
        help="Figure 4, Table 2 and rliable statistics from run directories (pip install 'dpsac[report]')",
        description="Read run directories (never the agents) and write curves.png/pdf, table.md/tex, "
        "aggregate.md/png/pdf and summary.json.",
    )
    rp.add_argument("runs", type=Path, help="root of the run directories, <runs>/<env>/<label>/seed_<k>/")
    rp.add_argument("--out", type=Path, default=Path("report"), help="directory to write into (default: report)")
    rp.add_argument(
        "--bootstrap-band", action="store_true", help="also shade each curve's 95%% bootstrap CI of the mean"
    )
    rp.add_argument("--bootstrap-reps", type=int, default=2000, help="bootstrap resamples (default: 2000)")
    rp.add_argument(
        "--budgets",
        nargs="+",
        type=int,
        default=list(DEFAULT_BUDGETS),
        metavar="STEPS",
        help="fixed budgets of Table 2, where reached (default: 100000 300000 1000000)",
    )
    for kind, default in (("random", "D4RL's random-policy"), ("reference", "D4RL's expert")):
        rp.add_argument(
            f"--{kind}-score",
            dest=f"{kind}_scores",
            action="append",
            default=[],
            metavar="ENV=RETURN",
            help=f"{kind} return of a task for the normalised scores, by id or name (Hopper-v5=... or "
            f"Hopper=...); repeatable (default: {default} returns for Ant, HalfCheetah, Hopper, Walker2d)",
        )
    rp.add_argument(
        "--compare",
        nargs="+",
        default=[],
        metavar="A:B",
        help="label pairs to compare on each task at each budget, into compare.md: means, IQMs, the difference "
        "A - B with its 95%% stratified-bootstrap interval, IQM(A) / IQM(B) with its interval and the permutation "
        "p-value of IQM(A) - IQM(B); e.g. sac:sb3-sac dpsac:sac",
    )
    rp.add_argument(
        "--compare-window",
        type=int,
        default=0,
        metavar="STEPS",
        help="score each seed in compare.md and aggregate.md by the mean of its evaluations in (budget - STEPS, "
        "budget], less at the mercy of one evaluation's noise (default: 0, the one evaluation at the budget)",
    )
    rp.add_argument("--seed", type=int, default=0, help="seed of the bootstraps (default: 0)")
    rp.add_argument(
        "--no-figures",
        dest="figures",
        action="store_false",
        help="write the tables and summary.json only, with the same numbers: no figure is drawn (seconds each)",
    )


def add_reproduce_parser(sub: Any) -> None:
    rr = sub.add_parser(
        "reproduce",
        help="train a run again from its config.json and compare its eval.csv and progress.csv with the record's",
        description="Train the run again with its own seed and settings, in a temporary directory, and compare "
        "every row of eval.csv and progress.csv both should hold with the record's, less the clocks. Exit status: "
        "0 identical, 1 a difference, 2 bad input.",
    )
    rr.add_argument("run_dir", type=Path, help="a run directory (holding config.json, eval.csv, progress.csv)")
    rr.add_argument(
        "--until",
        type=int,
        metavar="STEP",
        help="train up to this step and compare the rows up to it (default: the whole run, its total_steps)",
    )
    rr.add_argument(
        "--env",
        metavar="ID",
        help="the task (default: the registered Gymnasium id config.json names); a task made by your own code, "
        "'module:Name', is given here: dpsac never imports a module that a file names",
    )
    rr.add_argument(
        "--threads",
        type=int,
        default=1,
        metavar="N",
        help="CPU threads for XLA, which do not move a CPU's digits (default: 1, as sweeps run)",
    )
    rr.add_argument(
        "--device",
        choices=get_args(Device),
        help="where JAX runs (default: the run's own; cpu for a run that ran on the CPU)",
    )
    rr.add_argument(
        "--keep",
        type=Path,
        metavar="DIR",
        help="train into this new or empty directory and keep it (default: a temporary directory, removed)",
    )
    rr.add_argument("--no-progress", action="store_true", help="no progress bar (it is off anyway when not a TTY)")
    rr.add_argument("-q", "--quiet", action="store_true", help="log warnings only")
