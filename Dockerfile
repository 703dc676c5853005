FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY rig rig
COPY sim sim
COPY drivers drivers
COPY services services
COPY control control
COPY bench bench
COPY scenarios scenarios
RUN pip install --no-cache-dir . && mkdir -p logs
ENTRYPOINT ["rig"]
CMD ["--help"]
