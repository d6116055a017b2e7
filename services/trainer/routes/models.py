"""``/v1/models``: fitted models, their metadata and their bundles."""

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Response, status

from services.trainer.deps import ResourcesDep
from services.trainer.schemas import ID_PATTERN, ModelPublic, ModelsPublic

router = APIRouter(prefix="/models", tags=["models"])

ModelId = Annotated[str, Path(pattern=ID_PATTERN, description="model id")]


def _not_found(model_id: str) -> HTTPException:
    return HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no model {model_id!r} (GET /v1/models lists them)")


@router.get("", response_model=ModelsPublic)
def list_models(resources: ResourcesDep) -> ModelsPublic:
    models = resources.store.list()
    return ModelsPublic(data=models, count=len(models))


@router.get("/{model_id}", response_model=ModelPublic, responses={404: {"description": "no such model"}})
def read_model(model_id: ModelId, resources: ResourcesDep) -> ModelPublic:
    model = resources.store.get(model_id)
    if model is None:
        raise _not_found(model_id)
    return model


@router.get(
    "/{model_id}/blob",
    response_class=Response,
    responses={
        200: {
            "content": {"application/msgpack": {}},
            "description": "the model bundle (ModelBundle.to_bytes(), shared/bundle.py): the Bayesian model, the KNN, "
            "GMM and BC baselines fitted on the same demonstrations, and the lineage; its schema is the record's "
            "schema_name",
        },
        404: {"description": "no such model"},
    },
)
def read_model_blob(model_id: ModelId, resources: ResourcesDep) -> Response:
    blob = resources.store.blob(model_id)
    if blob is None:
        raise _not_found(model_id)
    return Response(content=blob, media_type="application/msgpack")
