"""python instantiate_cases.py FMU OTHER_FMU: the instantiations that crashed hosts (issue 18),
each in a child process forked for it, through the FMU's C API with ctypes (FMI 2.0 or 3.0);
prints one JSON object per case: {"case", "signal" (name or null), "instance" (true: not NULL),
"stepped" (true: it then initialised and took a step), "log" (the messages)}.

OTHER_FMU is another FMU of the same FMI version: its instantiation token and its resources
are the foreign ones. Needs only the standard library and fmpy (to unpack)."""
import ctypes
import json
import os
import pathlib
import shutil
import signal
import sys
import tempfile
import threading
import xml.etree.ElementTree as ET

from fmpy import extract

path, other = sys.argv[1], sys.argv[2]
folder, other_folder = extract(path), extract(other)


def description(unpacked):
    root = ET.parse(os.path.join(unpacked, "modelDescription.xml")).getroot()
    fmi = int(root.get("fmiVersion")[0])
    token = root.get("guid" if fmi == 2 else "instantiationToken")
    identifier = root.find("CoSimulation").get("modelIdentifier")
    platform = "linux64" if fmi == 2 else "x86_64-linux"
    return fmi, token, os.path.join(unpacked, "binaries", platform, identifier + ".so")


FMI, TOKEN, BINARY = description(folder)
_, OTHER_TOKEN, _ = description(other_folder)
RESOURCES = os.path.join(folder, "resources")
LOG = []

LOGGER2 = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
LOGGER3 = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)


class Callbacks2(ctypes.Structure):
    _fields_ = [("logger", LOGGER2), ("allocateMemory", ctypes.c_void_p), ("freeMemory", ctypes.c_void_p),
                ("stepFinished", ctypes.c_void_p), ("componentEnvironment", ctypes.c_void_p)]


libc = ctypes.CDLL(None)
keep = [LOGGER2(lambda env, name, status, category, message: LOG.append(message.decode())),
        LOGGER3(lambda env, status, category, message: LOG.append(message.decode()))]


def location(resources):
    """The resource argument as each version takes it: FMI 2.0 a URI, FMI 3.0 a path."""
    if resources is None or FMI == 3 or not resources.startswith("/"):
        return resources
    return pathlib.Path(resources).as_uri()


def encoded(text):
    return None if text is None else text.encode()


def instantiate(dll, resources, token=TOKEN, logger=True, name=b"case"):
    if FMI == 2:
        callbacks = Callbacks2(keep[0] if logger else LOGGER2(), ctypes.cast(libc.calloc, ctypes.c_void_p),
                               ctypes.cast(libc.free, ctypes.c_void_p), None, None)
        keep.append(callbacks)
        dll.fmi2Instantiate.restype = ctypes.c_void_p
        dll.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                        ctypes.POINTER(Callbacks2), ctypes.c_int, ctypes.c_int]
        return dll.fmi2Instantiate(name, 1, encoded(token), encoded(location(resources)), ctypes.byref(callbacks), 0, 1)
    dll.fmi3InstantiateCoSimulation.restype = ctypes.c_void_p
    dll.fmi3InstantiateCoSimulation.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_bool,
                                                ctypes.c_bool, ctypes.c_bool, ctypes.c_bool, ctypes.c_void_p,
                                                ctypes.c_size_t, ctypes.c_void_p, LOGGER3, ctypes.c_void_p]
    return dll.fmi3InstantiateCoSimulation(name, encoded(token), encoded(resources), False, True, False, False, None, 0,
                                           None, keep[1] if logger else LOGGER3(), None)


def step(dll, c):
    """Initialise and take one 1 ms step: True when every call answered OK."""
    c = ctypes.c_void_p(c)
    if FMI == 2:
        dll.fmi2SetupExperiment.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_double,
                                            ctypes.c_int, ctypes.c_double]
        dll.fmi2DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        return (dll.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == 0 and dll.fmi2EnterInitializationMode(c) == 0
                and dll.fmi2ExitInitializationMode(c) == 0 and dll.fmi2DoStep(c, 0.0, 1e-3, 1) == 0)
    dll.fmi3EnterInitializationMode.argtypes = [ctypes.c_void_p, ctypes.c_bool, ctypes.c_double, ctypes.c_double,
                                                ctypes.c_bool, ctypes.c_double]
    dll.fmi3DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_bool] + \
        [ctypes.c_void_p] * 4
    flags = [ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()]
    return (dll.fmi3EnterInitializationMode(c, False, 0.0, 0.0, False, 0.0) == 0
            and dll.fmi3ExitInitializationMode(c) == 0
            and dll.fmi3DoStep(c, 0.0, 1e-3, True, *[ctypes.byref(f) for f in flags]) == 0)


def free(dll, c):
    (dll.fmi2FreeInstance if FMI == 2 else dll.fmi3FreeInstance)(ctypes.c_void_p(c))


def odd_folder(name):
    """A copy of the resources in a folder whose path holds `name`."""
    where = os.path.join(tempfile.mkdtemp(), name, "resources")
    shutil.copytree(RESOURCES, where)
    return where


def threads(dll):
    """Five instances of this FMU made at once from five threads (ctypes releases the GIL)."""
    barrier, made = threading.Barrier(5), []

    def one(k):
        barrier.wait()
        made.append(instantiate(dll, RESOURCES, name=f"thread{k}".encode()))

    workers = [threading.Thread(target=one, args=(k,)) for k in range(5)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    ok = all(made) and all(step(dll, c) for c in made)
    for c in made:
        if c:
            free(dll, c)
    return ok


CASES = {
    "valid": lambda: (RESOURCES, TOKEN, True),
    "missing folder": lambda: ("/nonexistent/resources", TOKEN, True),
    "relative path": lambda: ("resources", TOKEN, True),
    "very long path": lambda: ("/" + "a" * 20000, TOKEN, True),
    "literal %20": lambda: (odd_folder("with%20space"), TOKEN, True),
    "binaries folder": lambda: (os.path.dirname(BINARY), TOKEN, True),
    "another FMU's resources": lambda: (os.path.join(other_folder, "resources"), TOKEN, True),
    "wrong token": lambda: (RESOURCES, "not-the-token", True),
    "empty token": lambda: (RESOURCES, "", True),
    "NULL token": lambda: (RESOURCES, None, True),
    "another FMU's token": lambda: (RESOURCES, OTHER_TOKEN, True),
    "NULL logger": lambda: (RESOURCES, TOKEN, False),
}


def child(case, write):
    dll = ctypes.CDLL(BINARY)
    if case == "five threads":
        write({"instance": True, "stepped": threads(dll)})
        return
    resources, token, logger = CASES[case]()
    c = instantiate(dll, resources, token, logger)
    stepped = bool(c) and step(dll, c)
    if c:
        free(dll, c)
    write({"instance": bool(c), "stepped": stepped})


for case in [*CASES, "five threads"]:
    read, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read)
        with os.fdopen(write_end, "w") as out:
            try:
                child(case, lambda record: out.write(json.dumps({**record, "log": LOG[-3:]})))
            finally:
                out.flush()
                os._exit(0)
    os.close(write_end)
    with os.fdopen(read) as pipe:
        text = pipe.read()
    _, status = os.waitpid(pid, 0)
    record = json.loads(text) if text else {"instance": None, "stepped": None, "log": []}
    crashed = signal.Signals(os.WTERMSIG(status)).name if os.WIFSIGNALED(status) else None
    print(json.dumps({"case": case, "signal": crashed, **record}), flush=True)
