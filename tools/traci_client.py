#!/usr/bin/env python3
"""SUMO's own Python TraCI client, driven the way destine drives SUMO.

Used by destine's conformance test and by `destine bench sumo`: it starts
sumo with the same options as destine (step length 0.1 s, seed, no step log),
subscribes to every vehicle as it departs and steps N times.

  traci_client.py dump  SUMO CFG SEED STEPS   # print row,step,id,x,y,angle,speed (repr)
  traci_client.py bench SUMO CFG SEED STEPS   # print {"steps": .., "vehicle_steps": .., "wall_s": ..}
"""
import json
import sys
import time

import traci
import traci.constants as tc

VARS = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_LENGTH, tc.VAR_WIDTH,
        tc.VAR_LANE_ID, tc.VAR_ROAD_ID, tc.VAR_VEHICLECLASS, tc.VAR_TYPE]


def main():
    mode, sumo, cfg, seed, steps = sys.argv[1:6]
    steps = int(steps)
    traci.start([sumo, "-c", cfg, "--step-length", "0.1", "--seed", seed,
                 "--no-step-log", "true"], stdout=sys.stderr)
    traci.simulation.subscribe([tc.VAR_DEPARTED_VEHICLES_IDS])
    for vid in traci.vehicle.getIDList():
        traci.vehicle.subscribe(vid, VARS)
    vehicle_steps = 0
    out = []
    t0 = time.perf_counter()
    for step in range(1, steps + 1):
        traci.simulationStep()
        for vid in traci.simulation.getSubscriptionResults()[tc.VAR_DEPARTED_VEHICLES_IDS]:
            traci.vehicle.subscribe(vid, VARS)
        results = traci.vehicle.getAllSubscriptionResults()
        vehicle_steps += len(results)
        if mode == "dump":
            for vid in sorted(results):
                r = results[vid]
                x, y = r[tc.VAR_POSITION]
                out.append(f"row,{step},{vid},{x!r},{y!r},{r[tc.VAR_ANGLE]!r},{r[tc.VAR_SPEED]!r}")
    wall_s = time.perf_counter() - t0
    traci.close()
    if mode == "dump":
        print("\n".join(out))
    else:
        print(json.dumps({"steps": steps, "vehicle_steps": vehicle_steps, "wall_s": wall_s}))


if __name__ == "__main__":
    main()
