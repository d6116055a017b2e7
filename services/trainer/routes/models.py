"""``/v1/models``: fitted models, their metadata and their bundles, and rollbacks to an older one."""

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Path, Response, status

from services.trainer.deps import Resources, ResourcesDep, require_write_token
from services.trainer.schemas import ID_PATTERN, ModelPublic, ModelsPublic

router = APIRouter(prefix="/models", tags=["models"])

ModelId = Annotated[str, Path(pattern=ID_PATTERN, description="model id")]


def _missing(model_id: str, resources: Resources) -> HTTPException:
    """409 with the reason for a model the store refuses, else 404."""
    refusal = resources.store.refusal(model_id)
    if refusal is not None:
        return HTTPException(status.HTTP_409_CONFLICT, detail=f"model {model_id!r} is refused: {refusal.reason}")
    return HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no model {model_id!r} (GET /v1/models lists them)")


@router.get("", response_model=ModelsPublic)
def list_models(resources: ResourcesDep) -> ModelsPublic:
    models = resources.store.list()
    return ModelsPublic(data=models, count=len(models), refused=resources.store.refused())


@router.get("/{model_id}", response_model=ModelPublic,
            responses={404: {"description": "no such model"}, 409: {"description": "the stored model is refused"}})
def read_model(model_id: ModelId, resources: ResourcesDep) -> ModelPublic:
    model = resources.store.get(model_id)
    if model is None:
        raise _missing(model_id, resources)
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
        409: {"description": "the stored model is refused (unsigned, foreign or corrupted)"},
    },
)
def read_model_blob(model_id: ModelId, resources: ResourcesDep) -> Response:
    bundle = resources.store.bundle(model_id)
    if bundle is None:
        raise _missing(model_id, resources)
    return Response(content=bundle, media_type="application/msgpack")


@router.post(
    "/{model_id}/rollback",
    response_model=ModelPublic,
    dependencies=[Depends(require_write_token)],
    responses={401: {"description": "missing or wrong bearer token"}, 404: {"description": "no such model"},
               409: {"description": "the model is the latest already, or refused"}},
)
def rollback_model(model_id: ModelId, resources: ResourcesDep) -> ModelPublic:
    """Make an older model the latest again: its bundle is signed anew with a higher sequence number and
    ``rollback_of`` naming the model that was latest, and published; policies following the newest model switch to
    it from their next episode (they refuse an older model sent again any other way)."""
    try:
        model = resources.store.rollback(model_id)
    except KeyError:
        raise _missing(model_id, resources) from None
    except ValueError as error:  # the latest already, or refused
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(error)) from None
    resources.publisher.publish(model)
    return model
