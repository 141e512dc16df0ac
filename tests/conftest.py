import os
import pathlib
import sys

# One BLAS thread, set before numpy is first imported and inherited by every process a test starts: the
# suite's linear algebra is on matrices of a few states, where OpenBLAS's thread pool only adds hand-offs,
# and on a loaded machine its waiting threads cost many times the work itself (docs/testing.md). An
# explicit setting in the environment wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

# distributed's own log lines off (warnings and errors stay), as `drillbench sweep` has them while its
# cluster starts: distributed forks the local workers from a helper thread, and a log line its event loop
# thread writes to the (captured) stderr at that moment leaves the stream's lock held in the child, which
# then hangs at its first write (bench.batch.engine.worker_start_method). Set before distributed is imported.
os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")

# A suite started in the background of a non-interactive shell (`nohup`, `cmd &`) gets SIGINT ignored, and
# every process it starts inherits that: a test that plays a user's Ctrl-C on a `drillbench` process would
# see it discarded. With Python's own handler here, the children start with SIGINT at its default (an
# ignored signal stays ignored across exec, a handled one does not). Each xdist worker imports this too.
import signal  # noqa: E402

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    except ValueError:                # not the main thread: nothing to change here
        pass

# No test runs on a cluster the user keeps alive (`drillbench cluster start`): sweeps and checks without
# --workers would use the default scheduler file's cluster (bench.batch.cluster.resolve_scheduler). The suite
# gets a private, empty cluster folder instead, removed when it ends.
import atexit  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402

os.environ["DRILLBENCH_CLUSTER_DIR"] = tempfile.mkdtemp(prefix="drillbench-test-cluster-")
atexit.register(shutil.rmtree, os.environ["DRILLBENCH_CLUSTER_DIR"], True)

import pytest  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))


@pytest.fixture(scope="session", autouse=True)
def built_fmus():
    """Build the FMUs that are missing or stale, once per session and explicitly: the runtime never
    compiles (a missing FMU is an error naming `drillbench build-fmus`), so the suite does it here."""
    from bench.fmu.build import build_stale

    return build_stale()


@pytest.fixture
def recorded_bus():
    """A fresh virtual CAN channel with every frame on it recorded: (bus config, hil_helpers.FrameRecorder)."""
    from hil_helpers import recorded_virtual_bus
    with recorded_virtual_bus() as pair:
        yield pair
