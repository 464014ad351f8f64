# Smoke scenario of the tools (launcher, recorder, replay): msv_tools.smoke's stand-in simulator and a
# listener. Not a thesis scenario; used by test/integration/test_tools.py.
scenario:
  name: _smoke
  final_time: 3.0
  mode: realtime
  sim_node: sim
  record: true
  namespace: /msv
  nodes:
    - name: sim
      module: msv_tools.smoke
      args: [sim]
      component: "msv_tools.smoke:SmokeSim"      # for --compose
    - name: listener
      module: msv_tools.smoke
      args: [listener]
      component: "msv_tools.smoke:Listener"
parameters:
  sim:
    ros__parameters:
      dt: 0.01
      speed: 10          # simulated seconds per wall second (an integer on purpose: float parameter)
      speed_north: 1.0
      start_settle: 0.0    # wait_for_start (set by msv-launch) gates the start
  listener:
    ros__parameters:
      count_file: ""
