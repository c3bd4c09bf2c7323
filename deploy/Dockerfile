# CPU image of the project: build with
#   docker build -f deploy/Dockerfile -t tandem .
# and run the main job with `docker run --rm -v $PWD/out:/opt/tandem/out tandem`.
# The GPU server image (CUDA from the host's toolkit) comes with the service.
FROM debian:12
WORKDIR /opt/tandem
COPY . .
RUN bash deploy/install-deps.sh \
 && TANDEM_BUILD_DIR=/opt/tandem/build bash deploy/build.sh -DTANDEM_CUDA=OFF -DTANDEM_BUILD_TESTS=OFF \
 && rm -rf /var/lib/apt/lists/*
CMD ["bash", "deploy/run-demo.sh"]
