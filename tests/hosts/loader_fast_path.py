"""python loader_fast_path.py MasterPlant.fmu: fmi2SetReal, fmi2GetReal, fmi2DoStep and fmi2Reset
of the native loader's fast path (fmus/native/loader.c), through fmpy's raw calls; prints JSON
for tests/test_native_hosts.py."""
import ctypes
import json
import sys

from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

path = sys.argv[1]
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
log = []
callbacks = fmi2CallbackFunctions()
callbacks.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, category, message: log.append([status, message.decode()]))
callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="plant")
fmu.instantiate(callbacks=callbacks, loggingOn=True)
dll, c = fmu.dll, fmu.component
# the slave names itself in this attribute; the loader takes it (and the fast path) at once
out = {"attribute_left": hasattr(sys, "_teleop_fmu_new_slave")}


def set_real(names_or_refs, values):
    refs = [vr[n] if isinstance(n, str) else n for n in names_or_refs]
    return dll.fmi2SetReal(c, (ctypes.c_uint * len(refs))(*refs), len(refs), (ctypes.c_double * len(refs))(*values))


def get_real(names_or_refs):
    refs = [vr[n] if isinstance(n, str) else n for n in names_or_refs]
    buf = (ctypes.c_double * len(refs))()
    status = dll.fmi2GetReal(c, (ctypes.c_uint * len(refs))(*refs), len(refs), buf)
    return status, list(buf)


def start(q0):
    fmu.setupExperiment(startTime=0.0)
    set_real(["q0"], [q0])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()


start(0.25)
out["set"] = set_real(["tau", "f_ext"], [2.0, -1.5])
out["get"] = get_real(["tau", "f_ext", "q"])
out["step"] = dll.fmi2DoStep(c, 0.0, 0.01, 1)
out["after_step"] = get_real(["q", "qd"])
before = len(log)
out["unknown_set"] = set_real([987654], [1.0])
out["unknown_get"] = get_real([987654])[0]
out["unknown_log"] = log[before:]
out["reset"] = dll.fmi2Reset(c)
start(-0.5)
out["after_reset"] = get_real(["q", "tau"])
out["set_after_reset"] = set_real(["tau"], [3.0])
out["get_after_reset"] = get_real(["tau"])
fmu.terminate()
fmu.freeInstance()
print(json.dumps(out))
