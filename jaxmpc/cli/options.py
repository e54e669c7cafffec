"""Options that several ``jaxmpc`` subcommands share (one definition each, with units)."""

from jaxmpc import argtypes, catalog

__all__ = ["robot", "gait", "estimator", "dtype", "friction", "mpc_weights", "chunks", "progress", "json", "dispatch"]


def robot(parser):
    """``--robot NAME`` from :data:`jaxmpc.catalog.ROBOTS`."""
    parser.add_argument("--robot", type=argtypes.choice(catalog.ROBOTS, "robot"), default="solo12",
                        help=f"robot: {', '.join(catalog.ROBOTS)} (default solo12)")


def gait(parser):
    """``--gait NAME`` from :data:`jaxmpc.catalog.GAITS`."""
    parser.add_argument("--gait", type=argtypes.choice(catalog.GAITS, "gait"), default="walking_trot",
                        help=f"gait: {', '.join(catalog.GAITS)} (default walking_trot)")


def estimator(parser):
    """``--estimator perfect|complementary`` from :data:`jaxmpc.catalog.ESTIMATORS`."""
    parser.add_argument("--estimator", type=argtypes.choice(catalog.ESTIMATORS, "estimator"), default="perfect",
                        help="state the controller sees: perfect (the simulator's) or complementary (estimated from "
                             "the IMU and joint encoders, jaxmpc.estimator) (default perfect)")


def dtype(parser, what="floating dtype"):
    """``--dtype float32|float64``."""
    parser.add_argument("--dtype", type=argtypes.choice(catalog.DTYPES, "dtype"), default="float32",
                        help=f"{what}: float32 (the GPU's) or float64 (default float32)")


def friction(parser, help="foot/ground friction coefficient (default 1.0)"):
    """``--friction MU``."""
    parser.add_argument("--friction", type=argtypes.positive_float, default=1.0, help=help)


def mpc_weights(parser, default="seed", default_help="seed"):
    """``--mpc-weights seed|later`` (``default`` None: the command fills it in; ``default_help`` says with what)."""
    parser.add_argument("--mpc-weights", type=argtypes.choice(catalog.STATE_WEIGHT_SETS, "MPC state weights"),
                        default=default,
                        help="MPC state weights: seed (2020) or later (the original's later, stiffer height and yaw; "
                             f"needed for 1 m/s, pacing and bounding) (default {default_help})")


def chunks(parser):
    """``--chunk N`` and ``--max-chunks N`` of a resumable experiment."""
    parser.add_argument("--chunk", type=argtypes.positive_int, default=1024,
                        help="runs simulated at once; a folder keeps the chunk of its first run (default 1024)")
    parser.add_argument("--max-chunks", type=argtypes.positive_int, default=None,
                        help="stop after this many chunks (a rerun resumes; default: all)")


def progress(parser):
    """``--no-progress``."""
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def json(parser):
    """``--json PATH``."""
    parser.add_argument("--json", type=argtypes.output_path(".json"), metavar="PATH",
                        help="also write the printed figures as JSON to PATH")


def dispatch(parser, default, why):
    """``--dispatch async|sync``: JAX's CPU dispatch, set by the command line before JAX starts."""
    parser.add_argument("--dispatch", type=argtypes.choice(catalog.DISPATCH, "dispatch"), default=default,
                        help=f"JAX's CPU dispatch: async (JAX's default: computations run on a worker thread) or sync "
                             f"(on the calling thread: {why}) (default {default})")
