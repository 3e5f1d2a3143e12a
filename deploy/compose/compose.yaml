# A router, N agents and the dashboard on one host's network (no Docker engine runs on the
# development machines: tests/test_deploy.py parses and checks this file). The agents here run
# against the simulator's CAN transport; in a car each agent gets --can socketcan:can0.
# Start the world first (platoon-sim --external-agents ...) and point the agents at it.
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
    command: ["platoon-agent", "--id", "0", "--config", "/run/platoon/agent-0.toml", "--certs", "/run/platoon/certs", "--zenoh-connect", "tcp/127.0.0.1:7448"]
  agent-1:
    <<: *agent
    command: ["platoon-agent", "--id", "1", "--config", "/run/platoon/agent-1.toml", "--certs", "/run/platoon/certs", "--zenoh-connect", "tcp/127.0.0.1:7448"]
  agent-2:
    <<: *agent
    command: ["platoon-agent", "--id", "2", "--config", "/run/platoon/agent-2.toml", "--certs", "/run/platoon/certs", "--zenoh-connect", "tcp/127.0.0.1:7448"]
  agent-3:
    <<: *agent
    command: ["platoon-agent", "--id", "3", "--config", "/run/platoon/agent-3.toml", "--certs", "/run/platoon/certs", "--zenoh-connect", "tcp/127.0.0.1:7448"]
  dashboard:
    image: platoon:latest
    network_mode: host
    command: ["platoon-dashboard", "--zenoh-connect", "tcp/127.0.0.1:7448", "--port", "8080"]
    depends_on: [router]
