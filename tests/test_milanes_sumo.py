"""SumoACC / SumoCACC against Eclipse SUMO's own ACC and CACC car-following models (libsumo).

SUMO drives a chain L (replayed leader) -> F (CACC, behind a non-CACC: ACC fallback) -> G (CACC
behind a CACC) -> H (ACC); every step our controllers get the same state (built from SUMO's
positions and speeds) and must return the acceleration SUMO applied, (v' - v) / dt. SUMO runs in
a subprocess (libsumo holds one simulation per process).
"""

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mixedplatoon.controllers.milanes import SumoACC, SumoCACC, sumo_dynamic_margin
from mixedplatoon.physics.observe import observe_platoon
from mixedplatoon.units import FREE_FLOW_SPEED_MPS, VEHICLE_LENGTH_M

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import libsumo as ls
    d = sys.argv[1]
    open(d + "/r.nod.xml", "w").write(
        '<nodes><node id="a" x="0" y="0"/><node id="b" x="20000" y="0"/></nodes>')
    open(d + "/r.edg.xml", "w").write(
        '<edges><edge id="e" from="a" to="b" numLanes="1" speed="%r"/></edges>'
        % float(sys.argv[3]))
    import subprocess
    subprocess.run([sys.argv[2], "-n", d + "/r.nod.xml", "-e", d + "/r.edg.xml",
                    "-o", d + "/r.net.xml"], check=True, capture_output=True)
    common = ('length="4.572" minGap="2.5" accel="3.9624" decel="3.9624" emergencyDecel="9" '
              'sigma="0" speedFactor="1" speedDev="0"')
    open(d + "/r.rou.xml", "w").write(f'''<routes>
    <vType id="lead" {common}/>
    <vType id="cacc" carFollowModel="CACC" tau="0.6" {common}/>
    <vType id="acc" carFollowModel="ACC" tau="1.0" {common}/>
    <route id="r" edges="e"/>
    <vehicle id="L" type="lead" route="r" depart="0" departPos="300" departSpeed="15"
     insertionChecks="none"/>
    <vehicle id="F" type="cacc" route="r" depart="0" departPos="278" departSpeed="15"
     insertionChecks="none"/>
    <vehicle id="G" type="cacc" route="r" depart="0" departPos="260" departSpeed="15"
     insertionChecks="none"/>
    <vehicle id="H" type="acc" route="r" depart="0" departPos="233" departSpeed="15"
     insertionChecks="none"/>
    </routes>''')
    ls.start(["sumo", "-n", d + "/r.net.xml", "-r", d + "/r.rou.xml", "--step-length", "0.1",
              "--step-method.ballistic", "true", "--collision.action", "warn",
              "--no-step-log", "true", "--no-warnings", "true"])
    ls.simulationStep()
    ls.vehicle.setSpeedMode("L", 0)
    vl = json.loads(sys.argv[4])
    out = {"x": [], "v": [], "a": []}
    for t, v in enumerate(vl):
        ls.vehicle.setSpeed("L", v)
        ids = ("L", "F", "G", "H")
        out["x"].append([ls.vehicle.getLanePosition(i) for i in ids])
        out["v"].append([ls.vehicle.getSpeed(i) for i in ids])
        out["a"].append([ls.vehicle.getAcceleration(i) for i in ids])
        ls.simulationStep()
    ls.close()
    print(json.dumps(out))
    """
)


def leader_speeds(n: int = 700) -> np.ndarray:
    """Sinusoidal cruising, a -2 m/s^2 braking to 4 m/s, then a 1 m/s^2 recovery to 14 m/s."""
    t = np.arange(n) * 0.1
    v = 15.0 + 3.0 * np.sin(2 * np.pi * t / 20.0)
    k = 300
    brake = np.maximum(v[k - 1] - 0.2 * np.arange(1, n - k + 1), 4.0)
    k2 = k + int(np.argmax(brake <= 4.0)) + 30
    brake[k2 - k :] = np.minimum(4.0 + 0.1 * np.arange(1, n - k2 + 1), 14.0)
    v[k:] = brake
    return v


@pytest.fixture(scope="module")
def sumo_run(tmp_path_factory):
    pytest.importorskip("libsumo")
    netconvert = Path(sys.executable).parent / "netconvert"
    if not netconvert.exists():
        netconvert = shutil.which("netconvert")
    if not netconvert:
        pytest.skip("netconvert not found")
    d = tmp_path_factory.mktemp("sumo_milanes")
    vl = leader_speeds()
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            SCRIPT,
            str(d),
            str(netconvert),
            repr(FREE_FLOW_SPEED_MPS),
            json.dumps(vl.tolist()),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    return {k: np.array(v) for k, v in out.items()}


def _commands(run):
    x, v, a = run["x"], run["v"], run["a"]
    lengths = np.full((1, 4), VEHICLE_LENGTH_M)
    lengths[0, 0] = np.nan
    cacc, acc = SumoCACC(), SumoACC()
    cacc.reset(1, "000")
    acc.reset(1, "000")
    mine = np.empty((len(x) - 1, 3))
    for t in range(len(x) - 1):
        obs = observe_platoon(x[t][None], v[t][None], a[t][None], lengths)
        mine[t, :2] = cacc(obs)[0, 1:3]
        mine[t, 2] = acc(obs)[0, 3]
    sumo = np.diff(v, axis=0)[:, 1:] / 0.1
    return mine, sumo


@pytest.mark.sumo
def test_commands_equal_sumo_every_step(sumo_run):
    mine, sumo = _commands(sumo_run)
    assert np.abs(mine - sumo).max() < 1e-11  # measured 3.6e-14 m/s^2
    # the run really exercised low speeds (margin 2 m) and speeds above 15 m/s
    v = sumo_run["v"][:, 1:]
    assert v.min() < 10.8 and v.max() > 15.0


@pytest.mark.sumo
def test_sumo_modes_all_visited(sumo_run):
    """Both CACC modes seen behind a CAV (closing and collision avoidance), ACC CA and closing."""
    x, v = sumo_run["x"], sumo_run["v"]
    g = x[:, 1] - x[:, 2] - VEHICLE_LENGTH_M - 2.5
    e_cacc = g - 0.6 * v[:, 2]
    assert (e_cacc < 0).any() and (e_cacc > 0.2).any()
    gh = x[:, 2] - x[:, 3] - VEHICLE_LENGTH_M - 2.5
    e_acc = gh - v[:, 3] - sumo_dynamic_margin(v[:, 3])
    assert (e_acc < 0).any() and (e_acc > 0.2).any()
