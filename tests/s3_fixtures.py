"""A local S3 server for the tests: moto's threaded server, one per test session, and a fresh
bucket per test. No network beyond localhost; explicit test credentials only."""

import os
import uuid

import pytest

TEST_ENV = {
    "AWS_ACCESS_KEY_ID": "testing",
    "AWS_SECRET_ACCESS_KEY": "testing",
    "AWS_DEFAULT_REGION": "us-east-1",
    "AWS_EC2_METADATA_DISABLED": "true",
    "AWS_CONFIG_FILE": os.devnull,
    "AWS_SHARED_CREDENTIALS_FILE": os.devnull,
    "AWS_MAX_ATTEMPTS": "2",
}
PART_MIN = 1024
"""The smallest part the test server accepts, so that multipart uploads stay small in tests."""


@pytest.fixture(scope="session")
def s3_endpoint():
    """The URL of a moto S3 server on 127.0.0.1 (it honours If-None-Match and If-Match)."""
    os.environ.setdefault("S3_UPLOAD_PART_MIN_SIZE", str(PART_MIN))  # read when moto loads
    from moto.server import ThreadedMotoServer

    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    _, port = server.get_host_and_port()
    yield f"http://127.0.0.1:{port}"
    server.stop()


@pytest.fixture
def s3_env(s3_endpoint, monkeypatch):
    """The standard AWS variables pointed at the test server (and nothing from ~/.aws)."""
    for key, value in {**TEST_ENV, "AWS_ENDPOINT_URL": s3_endpoint}.items():
        monkeypatch.setenv(key, value)
    for key in ("AWS_SESSION_TOKEN", "AWS_PROFILE", "AWS_ENDPOINT_URL_S3"):
        monkeypatch.delenv(key, raising=False)
    return s3_endpoint


@pytest.fixture
def s3_bucket(s3_env):
    """A new, empty bucket on the test server; its name."""
    import boto3

    name = f"irpo-{uuid.uuid4().hex[:16]}"
    client = boto3.client("s3", endpoint_url=s3_env)
    client.create_bucket(Bucket=name)
    yield name
    for page in client.get_paginator("list_objects_v2").paginate(Bucket=name):
        for o in page.get("Contents", ()):
            client.delete_object(Bucket=name, Key=o["Key"])
