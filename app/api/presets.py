"""Named parameter sets stored as JSON files; ``paper`` and ``default`` are built in."""

from __future__ import annotations

from fastapi import APIRouter, Body, Depends, HTTPException, Path, status

from cabletrack.app.api.deps import field_errors_response, get_service, require_token
from cabletrack.app.api.models import ParamsResponse, Preset, PresetList, PresetSaveRequest
from cabletrack.app.names import validate_preset_name
from cabletrack.app.params_store import ParamsError, build_params
from cabletrack.app.service import Service
from cabletrack.detector import DetectorParams

router = APIRouter(tags=["presets"])
PresetName = Path(description="1-64 letters, digits, '_' or '-'")


def _checked(name: str) -> str:
    try:
        return validate_preset_name(name)
    except ValueError as exc:
        raise field_errors_response([("name", str(exc))], "path") from None


def _load(service: Service, name: str) -> DetectorParams:
    try:
        return service.presets.load(_checked(name))
    except KeyError:
        raise HTTPException(status.HTTP_404_NOT_FOUND,
                            f"no preset {name!r}; known: {', '.join(service.presets.names())}") from None
    except ParamsError as exc:
        raise field_errors_response(exc.errors, "preset") from None


@router.get("/presets", response_model=PresetList)
def list_presets(service: Service = Depends(get_service)):
    return {"presets": [{"name": n, "builtin": service.presets.is_builtin(n)} for n in service.presets.names()]}


@router.get("/presets/{name}", response_model=Preset)
def get_preset(name: str = PresetName, service: Service = Depends(get_service)):
    return {"name": name, "builtin": service.presets.is_builtin(name), "params": _load(service, name).to_dict()}


@router.put("/presets/{name}", response_model=Preset, dependencies=[Depends(require_token)],
            responses={409: {"description": "Built-in presets are read-only"},
                       422: {"description": "Bad params, or an accumulator too large for the current frames"}})
def put_preset(name: str = PresetName, body: PresetSaveRequest | None = Body(None),
               service: Service = Depends(get_service)):
    """Save the live params under ``name``, or the given ``params`` over the defaults."""
    _checked(name)
    try:
        params = (service.store.state.params if body is None or body.params is None
                  else build_params(DetectorParams.default(), body.params))
        errors = service.params_errors(params)  # a preset that could not be applied is no use
        if errors:
            raise ParamsError(errors)
        service.presets.save(name, params)
    except ParamsError as exc:
        raise field_errors_response(exc.errors, "params") from None
    except PermissionError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return {"name": name, "builtin": False, "params": params.to_dict()}


@router.delete("/presets/{name}", status_code=status.HTTP_204_NO_CONTENT, dependencies=[Depends(require_token)])
def delete_preset(name: str = PresetName, service: Service = Depends(get_service)):
    try:
        service.presets.delete(_checked(name))
    except KeyError:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no saved preset {name!r}") from None
    except PermissionError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None


@router.post("/presets/{name}/apply", response_model=ParamsResponse, dependencies=[Depends(require_token)],
             responses={422: {"description": "A bad preset file, or one whose accumulator is too large for "
                                             "the current frames; the live params stay"}})
def apply_preset(name: str = PresetName, service: Service = Depends(get_service)):
    """Make the preset the live params (``paper`` or ``default`` resets to those)."""
    params = _load(service, name)
    try:
        return service.store.replace(params, "preset", preset=name).to_dict()
    except ParamsError as exc:
        raise field_errors_response(exc.errors, "preset") from None
