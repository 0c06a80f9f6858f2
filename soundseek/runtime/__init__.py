"""Running: the Zenoh transport (``transport``), the engines (``engines``: in memory, batch, replay,
the sweeps' pool), one OS process per node (``processes``) and the launcher and run plans
(``orchestration``)."""
