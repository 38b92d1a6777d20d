# SCHED_FIFO in the containers: an rtprio limit of 10 for the unprivileged runtime user (the engine must be
# allowed to raise it: where dockerd's own hard limit is 0, runc refuses to start the container with "error
# setting rlimit type 14"), and a real-time budget for a cgroup v1 kernel with RT group scheduling
# (cpu.rt_runtime_us exists under /sys/fs/cgroup/cpu): there every container's group starts with none, so
# SCHED_FIFO is refused even with rtprio / CAP_SYS_NICE (the processes log it and use the normal scheduler).
# Needs a dockerd started with a budget to hand out (dockerd --cpu-rt-runtime=950000; each container below
# takes 300 ms of every second at most: the kernel's RT throttling keeps the machine responsive).
#
#   docker compose -f docker/docker-compose.yml -f docker/docker-compose.rt.yml --profile delay-0.2 up --build
#
# Without such a dockerd, containers with cpu_rt_runtime fail to start: leave this file out.
x-rt: &rt
  ulimits:
    rtprio: 10               # SCHED_FIFO up to the processes' priority 10 for the unprivileged runtime user
  cpu_rt_runtime: 300000   # us
  cpu_rt_period: 1000000    # us

services:
  plant: *rt
  gateway: *rt
  plant-delay-0.2: *rt
  gateway-delay-0.2: *rt
  plant-delay-0.4: *rt
  gateway-delay-0.4: *rt
  plant-delay-variable: *rt
  gateway-delay-variable: *rt
  plant-gcs: *rt
  gateway-gcs: *rt
  plant-gcs-delay-0.2: *rt
  gateway-gcs-delay-0.2: *rt
  plant-gcs-delay-variable: *rt
  gateway-gcs-delay-variable: *rt
  plant-full-delay-0.2: *rt
  gateway-full-delay-0.2: *rt
  plant-gcs-full-delay-0.2: *rt
  gateway-gcs-full-delay-0.2: *rt
  plant-fleet: *rt
  gateway-fleet: *rt
