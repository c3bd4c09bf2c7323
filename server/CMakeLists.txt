# server/: the mapping server. The GPU-heavy libraries (tsdf/, later mvs/)
# need only Eigen, CUDA and LibTorch, so they build on a bare GPU host.
tandem_add_parts(tsdf mvs mesh service dds apps)
