"""The training service: a REST API that fits ``HybridModel`` and its baselines on recorded demonstrations and
ships them as model bundles.

    python -m services.trainer --data-dir data --port 8000        # serves http://127.0.0.1:8000/docs
    POST /v1/training-jobs {}                                       # the "hexapod" preset; 202 + Location: ...
    POST /v1/training-jobs {"preset": "paper", "nu": 0.1}           # a preset with overrides (shared/training.py)
    GET  /v1/training-jobs/<id>                                     # queued | running | succeeded | failed
    GET  /v1/models/<model_id>/blob                                 # ModelBundle.to_bytes() (shared/bundle.py)

Fits run in a spawned worker process pool (``jobs``), models are files in a store directory (``store``) and
every new model is put on Zenoh under ``mimic/models/<id>``; a queryable serves ``mimic/models/latest`` to
policies that start later (``publisher``).
"""
