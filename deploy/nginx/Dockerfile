# nginx from Debian, on the same base image as exoserve's (scripts/docker-smoke passes BASE).
ARG BASE=debian:bookworm-slim
FROM ${BASE}
ENV DEBIAN_FRONTEND=noninteractive
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends nginx-light \
    && rm -rf /var/lib/apt/lists/* /etc/nginx/sites-enabled/default
COPY exoserve.conf /etc/nginx/conf.d/exoserve.conf
EXPOSE 8000
CMD ["nginx", "-g", "daemon off;"]
