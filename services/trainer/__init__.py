"""The training service: a REST API that fits ``HybridModel`` on recorded demonstrations and ships the models.

    python -m services.trainer --data-dir data --port 8000        # serves http://127.0.0.1:8000/docs
    POST /v1/training-jobs {"bandwidth": 0.05, "nu": 0.01}          # 202 + Location: /v1/training-jobs/<id>
    GET  /v1/training-jobs/<id>                                     # queued | running | succeeded | failed
    GET  /v1/models/<model_id>/blob                                 # HybridModel.to_bytes()

Fits run in a spawned worker process pool (``jobs``), models are files in a store directory (``store``) and
every new model is put on Zenoh under ``mimic/models/<id>``; a queryable serves ``mimic/models/latest`` to
policies that start later (``publisher``).
"""
