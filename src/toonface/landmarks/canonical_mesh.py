"""MediaPipe's canonical face mesh and its rigid-pose landmarks, read from the
``face_landmarker.task`` file itself (a zip whose geometry-pipeline metadata is a protobuf).

The message layout (MediaPipe's ``geometry_pipeline_metadata.proto``, the fields we read):
``GeometryPipelineMetadata { Mesh3d canonical_mesh = 1; repeated WeightedLandmarkRef
procrustes_landmark_basis = 2; }``, ``Mesh3d { repeated float vertex_buffer = 3;
repeated uint32 index_buffer = 4; }`` (5 floats a vertex: x, y, z in centimetres, u, v) and
``WeightedLandmarkRef { uint32 landmark_id = 1; float weight = 2; }``.  The classes are built
at import from that description with the protobuf library (no generated code to ship).
"""
from __future__ import annotations

import io
import zipfile
from functools import lru_cache

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError

from toonface.errors import TemplateError

GEOMETRY_ENTRY = "geometry_pipeline_metadata_landmarks.binarypb"


@lru_cache(maxsize=1)
def metadata_class():
    """The ``GeometryPipelineMetadata`` message class (only the fields above)."""
    field = descriptor_pb2.FieldDescriptorProto
    proto = descriptor_pb2.FileDescriptorProto(name="toonface_geometry_metadata.proto",
                                               package="toonface", syntax="proto2")
    mesh = proto.message_type.add(name="Mesh3d")
    mesh.field.add(name="vertex_buffer", number=3, label=field.LABEL_REPEATED, type=field.TYPE_FLOAT)
    mesh.field.add(name="index_buffer", number=4, label=field.LABEL_REPEATED, type=field.TYPE_UINT32)
    ref = proto.message_type.add(name="WeightedLandmarkRef")
    ref.field.add(name="landmark_id", number=1, label=field.LABEL_OPTIONAL, type=field.TYPE_UINT32)
    ref.field.add(name="weight", number=2, label=field.LABEL_OPTIONAL, type=field.TYPE_FLOAT)
    meta = proto.message_type.add(name="GeometryPipelineMetadata")
    meta.field.add(name="canonical_mesh", number=1, label=field.LABEL_OPTIONAL, type=field.TYPE_MESSAGE,
                   type_name=".toonface.Mesh3d")
    meta.field.add(name="procrustes_landmark_basis", number=2, label=field.LABEL_REPEATED,
                   type=field.TYPE_MESSAGE, type_name=".toonface.WeightedLandmarkRef")
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("toonface.GeometryPipelineMetadata"))


def geometry_metadata(task_bytes: bytes):
    """The parsed metadata message of a face_landmarker.task (TemplateError if it has none)."""
    try:
        with zipfile.ZipFile(io.BytesIO(task_bytes)) as z:
            raw = z.read(GEOMETRY_ENTRY)
        message = metadata_class()()
        message.ParseFromString(raw)
    except (zipfile.BadZipFile, KeyError, DecodeError) as exc:
        raise TemplateError(f"face_landmarker.task: no readable {GEOMETRY_ENTRY} inside ({exc})") from exc
    return message


def read_procrustes_landmarks(task_bytes: bytes) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe's rigid-pose landmarks: (33,) ids and (33,) weights."""
    basis = geometry_metadata(task_bytes).procrustes_landmark_basis
    ids = np.array([e.landmark_id for e in basis], dtype=np.int64)
    weights = np.array([e.weight for e in basis], dtype=np.float64)
    return ids, weights


def read_canonical_mesh(task_bytes: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Canonical mesh from a face_landmarker.task: vertices (468, 3) cm, uv (468, 2), faces (898, 3)."""
    mesh = geometry_metadata(task_bytes).canonical_mesh
    buf = np.asarray(mesh.vertex_buffer, dtype=np.float64).reshape(-1, 5)
    faces = np.asarray(mesh.index_buffer, dtype=np.int64).reshape(-1, 3)
    return buf[:, :3], buf[:, 3:], faces
