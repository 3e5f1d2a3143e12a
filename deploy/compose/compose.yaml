# A router and N agents on one host's network (no Docker engine runs on the
# development machines: tests/test_deploy.py parses and checks this file). The agents here run
# against the simulator's CAN transport (--can platoon-sim:p1/<id>, lockstep=true: the bus stamps
# frames with the simulated time); in a car each agent gets --can socketcan:can0 instead.
# ./run/certs is `platoon-keys init run/certs --platoon p1 --vehicles 0,1,2,3`. The router
# enforces mutual TLS and the per-vehicle ACL; start the world beside it as CN "sim" (what
# tests/system/test_multihost.py runs across network namespaces):
#   platoon-sim --vehicles 4 --external-agents --certs run/certs --out run \
#     --zenoh-mode client --zenoh-connect tls/127.0.0.1:7447
# Each agent joins with its id and keys alone: the world hands it its run configuration over
# Zenoh, signed with the simulator's certificate.
# The dashboard (read-only, http://127.0.0.1:8765/ on this host) joins as CN "dashboard".
name: platoon
x-agent: &agent
  image: platoon:latest
  network_mode: host
  restart: on-failure
  stop_signal: SIGTERM
  stop_grace_period: 5s
  volumes:
    - ./run:/run/platoon:ro
  depends_on: [router]
services:
  router:
    image: platoon:latest
    network_mode: host
    command: ["platoon-router", "--certs", "/run/platoon/certs", "--listen", "tls/127.0.0.1:7447"]
    volumes:
      - ./run:/run/platoon:ro
  agent-0:
    <<: *agent
    command: ["platoon-agent", "--id", "0", "--certs", "/run/platoon/certs", "--zenoh-mode", "client", "--zenoh-connect", "tls/127.0.0.1:7447", "--can", "platoon-sim:p1/0", "--bus-kwargs", "lockstep=true"]
  agent-1:
    <<: *agent
    command: ["platoon-agent", "--id", "1", "--certs", "/run/platoon/certs", "--zenoh-mode", "client", "--zenoh-connect", "tls/127.0.0.1:7447", "--can", "platoon-sim:p1/1", "--bus-kwargs", "lockstep=true"]
  agent-2:
    <<: *agent
    command: ["platoon-agent", "--id", "2", "--certs", "/run/platoon/certs", "--zenoh-mode", "client", "--zenoh-connect", "tls/127.0.0.1:7447", "--can", "platoon-sim:p1/2", "--bus-kwargs", "lockstep=true"]
  agent-3:
    <<: *agent
    command: ["platoon-agent", "--id", "3", "--certs", "/run/platoon/certs", "--zenoh-mode", "client", "--zenoh-connect", "tls/127.0.0.1:7447", "--can", "platoon-sim:p1/3", "--bus-kwargs", "lockstep=true"]
  dashboard:
    image: platoon:latest
    network_mode: host
    restart: on-failure
    stop_signal: SIGTERM
    command: ["platoon-dashboard", "--port", "8765", "--certs", "/run/platoon/certs", "--zenoh-mode", "client", "--zenoh-connect", "tls/127.0.0.1:7447"]
    volumes:
      - ./run:/run/platoon:ro
    depends_on: [router]
