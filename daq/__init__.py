"""Hardware abstraction: channel map, backends (simulated bench, NI-DAQmx), the acquisition
engine, the live buffer and the HDF5 recording. Imports ``analysis``, never ``app``."""
