"""``recompose segmentation export``: our segmentation network as a model file for the ``model`` preset.

Writes :meth:`services.segmentation.net.SegmentationNet.predict` at the network's input size as
TorchScript (a trace) or ONNX (torch's exporter), batch dimension free, so it can be served
through ``services.segmentation.model_file`` (here, or by onnxruntime elsewhere) and a user's own
model can be checked against it. See docs/segmentation.md.
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

segmentation_app = typer.Typer(no_args_is_help=True, help="The segmentation expert's network and model files.")


class ExportFormat(str, Enum):
    onnx = "onnx"
    torchscript = "torchscript"


@segmentation_app.command("export")
def export(export_format: Annotated[ExportFormat, typer.Option("--format", help="onnx or torchscript.")],
           out: Annotated[Path, typer.Option("--out", help="Model file to write (.onnx; .pt or .ts).")],
           weights: Annotated[Path | None, typer.Option(
               help="Network weights (default: the shipped services/segmentation/weights/segmentation.pt).")] = None,
           ) -> None:
    """Export the segmentation network's heads at its input size, for the ``model`` preset."""
    from services.segmentation.exported import (
        ONNX_SUFFIXES,
        TORCHSCRIPT_SUFFIXES,
        export_onnx,
        export_torchscript,
    )
    from services.segmentation.learned import SHIPPED_WEIGHTS, load_weights

    path = weights if weights is not None else SHIPPED_WEIGHTS
    if not path.is_file():
        hint = "" if weights is not None else (" (no trained weights are installed: train them with "
                                               "`recompose train segmentation`, or pass --weights)")
        raise typer.BadParameter(f"weights file {path} does not exist{hint}", param_hint="--weights")
    suffixes = ONNX_SUFFIXES if export_format is ExportFormat.onnx else TORCHSCRIPT_SUFFIXES
    if out.suffix.lower() not in suffixes:
        raise typer.BadParameter(f"a {export_format.value} model file ends in {' or '.join(suffixes)} "
                                 f"(the model preset picks its runtime by suffix), got {out.name}", param_hint="--out")
    try:
        network, _ = load_weights(path)
    except (ValueError, RuntimeError) as exc:
        raise typer.BadParameter(f"{path}: {exc}", param_hint="--weights") from exc
    written = (export_onnx if export_format is ExportFormat.onnx else export_torchscript)(network, out)
    config = network.config
    typer.echo(f"wrote {written} ({export_format.value}, input (B, 4, {config.height}, {config.width})); serve it with "
               f"services.segmentation.model_file: {written} and model_input_size: [{config.width}, {config.height}]")


def register(app: typer.Typer) -> None:
    app.add_typer(segmentation_app, name="segmentation")
