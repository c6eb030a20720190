"""Detector parameters: read, patch, field descriptions, and the lighting mode."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Depends, Query

from cabletrack.app.api.deps import field_errors_response, get_service, require_token
from cabletrack.app.api.models import FieldSpec, LightingRequest, LightingResponse, ParamsPatch, ParamsResponse
from cabletrack.app.params_store import ParamsError
from cabletrack.app.service import Service
from cabletrack.detector.params import field_specs

router = APIRouter(tags=["params"])
POLARITY_OF_LIGHTING = {"natural": "dark", "artificial": "bright"}
LIGHTING_OF_POLARITY = {v: k for k, v in POLARITY_OF_LIGHTING.items()}


@router.get("/params", response_model=ParamsResponse)
def get_params(service: Service = Depends(get_service)):
    return service.store.state.to_dict()


@router.patch("/params", response_model=ParamsResponse, dependencies=[Depends(require_token)],
              responses={422: {"description": "One entry per bad field, also when the Hough accumulator for "
                                              "the current frames would be too large; nothing was changed"}})
def patch_params(patch: ParamsPatch, service: Service = Depends(get_service),  # type: ignore[valid-type]
                 source: Literal["rest", "ui"] = Query("rest", description="Who makes the change")):
    """Change some parameters. They apply from the next frame; every subscriber is told."""
    try:
        return service.store.update(patch.model_dump(exclude_unset=True), source).to_dict()
    except ParamsError as exc:
        raise field_errors_response(exc.errors) from None


@router.get("/params/fields", response_model=list[FieldSpec])
def get_param_fields():
    """Every parameter's type, default, bounds, choices and meaning, for building controls."""
    return field_specs()


@router.get("/lighting", response_model=LightingResponse)
def get_lighting(service: Service = Depends(get_service)):
    state = service.store.state
    return {"mode": LIGHTING_OF_POLARITY.get(state.params.polarity), "polarity": state.params.polarity,
            "version": state.version}


@router.put("/lighting", response_model=LightingResponse, dependencies=[Depends(require_token)])
def put_lighting(body: LightingRequest, service: Service = Depends(get_service)):
    """The vehicle controller states the lighting (as in the paper): natural light makes the
    target dark, the spotlight makes it bright."""
    state = service.store.update({"polarity": POLARITY_OF_LIGHTING[body.mode]}, "lighting")
    return {"mode": body.mode, "polarity": state.params.polarity, "version": state.version}
