"""The one way the HyperQueue scripts (sweep-hq.py, campaign-hq.py) run a job: on a running
server (its directory), or on a server and local workers started here (HyperQueue's Python API
from PyPI carries the engine), waiting until the job ends."""
from hyperqueue import Client, LocalCluster
from hyperqueue.cluster import WorkerConfig


def run_job(job, server_dir, local_dir, workers=1, cores=None):
    """`server_dir`: a running server's directory, or None to start one in `local_dir` with
    `workers` workers of `cores` cores each (None: all)."""
    def submit(client):
        client.wait_for_jobs([client.submit(job)])

    if server_dir:
        submit(Client(server_dir))
        return
    with LocalCluster(server_dir=str(local_dir), worker_config=WorkerConfig(cores=cores)) as cluster:
        for _ in range(workers - 1):
            cluster.start_worker(WorkerConfig(cores=cores))
        submit(cluster.client())
