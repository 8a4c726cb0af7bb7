"""The S3 backend (boto3): keys under ``s3://bucket/prefix``, on AWS or any server that speaks S3.

The endpoint, credentials and region come from the standard AWS settings only
(``AWS_ENDPOINT_URL``, ``AWS_ACCESS_KEY_ID``/``AWS_SECRET_ACCESS_KEY``, ``AWS_PROFILE``,
``AWS_REGION``…): nothing of the project's own. A create-only put is ``PutObject`` with
``If-None-Match: *`` (a multipart upload completes with it), a compare-and-swap ``If-Match:
<etag>``. Objects over :attr:`S3Storage.multipart_bytes` go up in parts; a failed or
interrupted upload is aborted, and one whose writer was killed stays invisible (S3 shows an
object only once its upload completes) until ``gc`` aborts it.

Every failure is one of the project's errors, in one line: an unreachable endpoint
(:class:`~irpo_data.base.errors.StorageUnavailable`), refused or missing credentials
(:class:`~irpo_data.base.errors.StorageDenied`), a missing bucket
(:class:`~irpo_data.base.errors.StoreNotFound`).
"""

from __future__ import annotations

import contextlib
import os
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from irpo_data.base.errors import (
    InvalidData,
    StorageDenied,
    StorageError,
    StorageUnavailable,
    StoreNotFound,
)
from irpo_data.core.storage import base

BUCKET = re.compile(r"[a-z0-9][a-z0-9.\-]{1,61}[a-z0-9]")
DENIED = frozenset({"AccessDenied", "InvalidAccessKeyId", "SignatureDoesNotMatch",
                    "ExpiredToken", "InvalidToken", "TokenRefreshRequired", "403",
                    "InvalidClientTokenId", "AuthorizationHeaderMalformed"})
MISSING = frozenset({"NoSuchKey", "404", "NotFound"})
CONFLICT_RETRIES = 5  # a 409 (another conditional write in flight on the key) is retried


class S3Storage(base.Storage):
    """Objects under ``prefix`` in ``bucket``, through one boto3 client."""

    multipart_bytes = 64 << 20
    """Objects larger than this go up as a multipart upload."""
    part_bytes = 16 << 20
    """The size of each part (S3 wants at least 5 MiB for all parts but the last)."""

    def __init__(self, bucket: str, prefix: str = "", client: Any = None):
        if not BUCKET.fullmatch(bucket):
            raise InvalidData(f"{bucket!r} is not an S3 bucket name (3 to 63 lower-case "
                              "letters, digits, '.' or '-')")
        self.bucket, self.prefix = bucket, prefix.strip("/")
        if self.prefix:
            base.check_key(self.prefix)
        self.url = f"s3://{bucket}" + (f"/{self.prefix}" if self.prefix else "")
        self.client = client if client is not None else make_client()

    @classmethod
    def from_url(cls, url: str) -> S3Storage:
        bucket, _, prefix = url.removeprefix("s3://").partition("/")
        return cls(bucket, prefix)

    @property
    def endpoint(self) -> str:
        return str(getattr(self.client.meta, "endpoint_url", None) or "AWS S3")

    def _full(self, key: str) -> str:
        base.check_key(key)
        return f"{self.prefix}/{key}" if self.prefix else key

    # -- reading --------------------------------------------------------------------------------

    def get(self, key: str) -> bytes:
        with self._mapped(key):
            return self.client.get_object(Bucket=self.bucket, Key=self._full(key))["Body"].read()

    def get_to(self, key: str, path: Path) -> base.ObjectInfo:
        with self._mapped(key):
            resp = self.client.get_object(Bucket=self.bucket, Key=self._full(key))
            with open(path, "wb") as fh:
                for chunk in resp["Body"].iter_chunks(8 << 20):
                    fh.write(chunk)
        return base.ObjectInfo(key, int(resp["ContentLength"]), resp["ETag"],
                          resp["LastModified"].timestamp())

    def head(self, key: str) -> base.ObjectInfo:
        with self._mapped(key):
            resp = self.client.head_object(Bucket=self.bucket, Key=self._full(key))
        return base.ObjectInfo(key, int(resp["ContentLength"]), resp["ETag"],
                          resp["LastModified"].timestamp())

    def list(self, prefix: str = "") -> list[base.ObjectInfo]:
        root = f"{self.prefix}/" if self.prefix else ""
        out = []
        with self._mapped(None):
            pages = self.client.get_paginator("list_objects_v2").paginate(
                Bucket=self.bucket, Prefix=root + prefix)
            for page in pages:
                for o in page.get("Contents", ()):
                    key = o["Key"][len(root):]
                    if key:
                        out.append(base.ObjectInfo(key, int(o["Size"]), o["ETag"],
                                              o["LastModified"].timestamp()))
        return sorted(out, key=lambda i: i.key)

    # -- writing --------------------------------------------------------------------------------

    def put_new(self, key: str, data: base.Data) -> base.ObjectInfo:
        if isinstance(data, Path) and data.stat().st_size > self.multipart_bytes:
            return self._multipart(key, data)
        return self._put(key, data, IfNoneMatch="*")

    def put_if_match(self, key: str, data: base.Data, etag: str) -> base.ObjectInfo:
        return self._put(key, data, IfMatch=etag)

    def _put(self, key: str, data: base.Data, **condition: str) -> base.ObjectInfo:
        full = self._full(key)
        for attempt in range(CONFLICT_RETRIES):
            with self._mapped(key, condition), _body(data) as (body, size):
                try:
                    resp = self.client.put_object(Bucket=self.bucket, Key=full, Body=body,
                                                  **condition)
                except _client_error() as e:
                    if _code(e) != "ConditionalRequestConflict" or \
                            attempt == CONFLICT_RETRIES - 1:
                        raise
                    time.sleep(0.05 * 2 ** attempt)
                    continue
            return base.ObjectInfo(key, size, resp["ETag"], time.time())
        raise AssertionError("unreachable")

    def _multipart(self, key: str, path: Path) -> base.ObjectInfo:
        """Upload ``path`` in parts and complete it create-only; any failure (a refused
        completion included) aborts the upload, so no part outlives it."""
        full = self._full(key)
        condition = {"IfNoneMatch": "*"}
        with self._mapped(key, condition):
            upload = self.client.create_multipart_upload(Bucket=self.bucket, Key=full)["UploadId"]
            try:
                parts = []
                with open(path, "rb") as fh:
                    while chunk := fh.read(self.part_bytes):
                        n = len(parts) + 1
                        resp = self.client.upload_part(Bucket=self.bucket, Key=full, Body=chunk,
                                                       UploadId=upload, PartNumber=n)
                        parts.append({"ETag": resp["ETag"], "PartNumber": n})
                resp = self.client.complete_multipart_upload(
                    Bucket=self.bucket, Key=full, UploadId=upload,
                    MultipartUpload={"Parts": parts}, **condition)
            except BaseException:
                with contextlib.suppress(Exception):
                    self.client.abort_multipart_upload(Bucket=self.bucket, Key=full,
                                                       UploadId=upload)
                raise
        return base.ObjectInfo(key, path.stat().st_size, resp["ETag"], time.time())

    def delete(self, key: str) -> None:
        with self._mapped(key):
            self.client.delete_object(Bucket=self.bucket, Key=self._full(key))

    def uploads(self) -> list[base.Upload]:
        root = f"{self.prefix}/" if self.prefix else ""
        out = []
        with self._mapped(None):
            pages = self.client.get_paginator("list_multipart_uploads").paginate(
                Bucket=self.bucket, Prefix=root)
            for page in pages:
                out += [base.Upload(u["Key"][len(root):], u["UploadId"], u["Initiated"].timestamp())
                        for u in page.get("Uploads", ())]
        return out

    def abort(self, upload: base.Upload) -> None:
        with contextlib.suppress(base.NoSuchObject), self._mapped(upload.key):
            self.client.abort_multipart_upload(Bucket=self.bucket, Key=self._full(upload.key),
                                               UploadId=upload.upload_id)

    # -- errors ---------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _mapped(self, key: str | None, condition: dict[str, str] | None = None) -> Iterator[None]:
        """Turn boto3's exceptions into the project's, in one line each."""
        from botocore import exceptions as bx

        where = f"{self.url}/{key}" if key else self.url
        try:
            yield
        except bx.ClientError as e:
            code, status = _code(e), e.response.get("ResponseMetadata", {}).get("HTTPStatusCode")
            if code in ("PreconditionFailed", "412") or status == 412:
                if condition and "IfNoneMatch" in condition:
                    raise base.AlreadyExists(f"{where} exists") from None
                raise base.PreconditionFailed(f"{where} changed since it was read") from None
            if code == "NoSuchBucket":
                raise StoreNotFound(f"no bucket {self.bucket!r} at {self.endpoint}; create it "
                                    f"(`aws s3 mb s3://{self.bucket}`) or fix the store's URL"
                                    ) from None
            if code in DENIED:
                raise StorageDenied(f"{where}: the storage at {self.endpoint} refused the "
                                    f"credentials ({code}); check AWS_ACCESS_KEY_ID, "
                                    "AWS_SECRET_ACCESS_KEY and the bucket's policy") from None
            if code in MISSING or status == 404:
                raise base.NoSuchObject(f"{where} is missing") from None
            message = e.response.get("Error", {}).get("Message") or str(e)
            raise StorageError(f"{where}: the storage answered {code}: {message}") from None
        except (bx.NoCredentialsError, bx.PartialCredentialsError):
            raise StorageDenied(f"{where}: no AWS credentials; set AWS_ACCESS_KEY_ID and "
                                "AWS_SECRET_ACCESS_KEY (or AWS_PROFILE)") from None
        except (bx.ConnectionError, bx.HTTPClientError, bx.IncompleteReadError,
                bx.ResponseStreamingError) as e:
            reason = str(e).splitlines()[0][:160]
            raise StorageUnavailable(f"{where}: cannot reach the storage at {self.endpoint} "
                                     f"({reason}); check AWS_ENDPOINT_URL and the network"
                                     ) from None
        except bx.BotoCoreError as e:
            raise StorageError(f"{where}: {str(e).splitlines()[0][:200]}") from None


SETTINGS = ("AWS_ENDPOINT_URL", "AWS_ENDPOINT_URL_S3", "AWS_ACCESS_KEY_ID",
            "AWS_SECRET_ACCESS_KEY", "AWS_SESSION_TOKEN", "AWS_PROFILE", "AWS_REGION",
            "AWS_DEFAULT_REGION", "AWS_MAX_ATTEMPTS", "AWS_RETRY_MODE", "AWS_CONFIG_FILE",
            "AWS_SHARED_CREDENTIALS_FILE", "AWS_EC2_METADATA_DISABLED")
"""The environment variables a client is made from: one client per process and settings."""
_CLIENTS: dict[tuple, Any] = {}


def make_client() -> Any:
    """An S3 client configured by the standard AWS settings, with short connect timeouts and
    the standard retry mode (``AWS_MAX_ATTEMPTS`` sets the attempts). Made once per process and
    settings (a client is thread-safe, and making one reads botocore's models: ~0.5 s)."""
    key = tuple(os.environ.get(k) for k in SETTINGS)
    if key not in _CLIENTS:
        import boto3
        from botocore.config import Config

        config = Config(connect_timeout=5, read_timeout=60, retries={"mode": "standard"})
        _CLIENTS[key] = boto3.session.Session().client("s3", config=config)
    return _CLIENTS[key]


def _client_error() -> type[Exception]:
    from botocore.exceptions import ClientError

    return ClientError


def _code(e: Exception) -> str:
    return str(getattr(e, "response", {}).get("Error", {}).get("Code", ""))


@contextlib.contextmanager
def _body(data: base.Data) -> Iterator[tuple[Any, int]]:
    """A put's body and size: the bytes, or the open file."""
    if isinstance(data, Path):
        with open(data, "rb") as fh:
            yield fh, data.stat().st_size
    else:
        yield bytes(data), len(data)
