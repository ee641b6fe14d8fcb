"""Shared fixtures: a recording writer factory on a temporary folder. Qt tests run offscreen."""

import os

import pytest

from analysis import Model, Parameters
from daq.recording import RecordingWriter, RunMetadata

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


@pytest.fixture
def writer_factory(tmp_path):
    """``make(name, channels, model=...)`` -> a writer factory for ``Acquisition``."""

    def make(name, channels, model=Model.TMD, parameters=None):
        path = tmp_path / name

        def factory(device):
            meta = RunMetadata(software_version="test", device=device, model=model,
                               parameters=parameters or Parameters())
            return RecordingWriter.create(path, channels, meta)

        factory.path = path
        return factory

    return make
