"""A Hub-compatible HTTP server on loopback, for the Hub round-trip tests (the real Hub is unreachable here).

No maintained local Hub server installs from PyPI here, so this implements only the endpoints that
huggingface_hub 1.33 calls for what MEMBOT pushes and loads (``HF_ENDPOINT`` points at it):

    POST /api/repos/create                                   create_repo
    POST /api/validate-yaml                                  RepoCard.validate (accepts any card)
    GET  /api/whoami-v2                                      whoami (auth check)
    GET  /api/{type}s/{repo}/revision/{rev}                  repo_info
    GET  /api/{type}s/{repo}/tree/{rev}[/{path}]             list_repo_tree (snapshot_download)
    GET  /api/{type}s/{repo}/refs                            list_repo_refs (LeRobot's codebase-version tag)
    POST /api/{type}s/{repo}/preupload/{rev}                 upload modes: always "regular" (no LFS/xet)
    POST /api/{type}s/{repo}/commit/{rev}                    create_commit (ndjson, base64 file contents)
    POST /api/{type}s/{repo}/tag/{rev}, /branch/{name}       create_tag, create_branch
    DELETE /api/{type}s/{repo}/tag/{tag}                     delete_tag (LeRobot re-tags v3.0 on every push)
    HEAD|GET /[datasets/]{repo}/resolve/{rev}/{path}         hf_hub_download

Writes need ``Authorization: Bearer <token>`` with a token the server knows (401 otherwise); private repos
also need it to be read. Everything lives in memory; every commit is a full snapshot.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, unquote, urlparse


@dataclass
class Repo:
    repo_id: str
    repo_type: str
    private: bool
    commits: dict[str, dict[str, bytes]] = field(default_factory=dict)  # sha -> {path: content}
    branches: dict[str, str] = field(default_factory=dict)  # name -> sha
    tags: dict[str, str] = field(default_factory=dict)

    def resolve(self, rev: str) -> str | None:
        rev = unquote(rev)
        for refs in (self.branches, self.tags):
            if rev in refs:
                return refs[rev]
        return rev if rev in self.commits else None


class HubState:
    def __init__(self, tokens: dict[str, str]):
        self.tokens = tokens  # token -> user name
        self.repos: dict[tuple[str, str], Repo] = {}
        self.lock = threading.Lock()
        self.requests: list[str] = []  # "METHOD path" of every request, for the tests to inspect


def _sha(data: bytes) -> str:
    return hashlib.sha1(data).hexdigest()


class Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    state: HubState

    def log_message(self, format: str, *args) -> None:  # keep test output clean
        pass

    # ------------------------------------------------------------------ plumbing
    def _send(self, status: int, body: bytes | dict | list = b"", headers: dict | None = None,
              head: bool = False) -> None:
        if isinstance(body, dict | list):
            body = json.dumps(body).encode()
            headers = {"Content-Type": "application/json", **(headers or {})}
        self.send_response(status)
        for k, v in (headers or {}).items():
            self.send_header(k, str(v))
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if not head:
            self.wfile.write(body)

    def _error(self, status: int, code: str, message: str, head: bool = False) -> None:
        self._send(status, {"error": message}, {"X-Error-Code": code, "X-Error-Message": message}, head=head)

    def _body(self) -> bytes:
        return self.rfile.read(int(self.headers.get("Content-Length") or 0))

    def _user(self) -> str | None:
        auth = self.headers.get("Authorization", "")
        token = auth[7:] if auth.startswith("Bearer ") else None
        return self.state.tokens.get(token) if token else None

    def _repo(self, repo_type: str, repo_id: str, write: bool, head: bool = False) -> Repo | None:
        repo = self.state.repos.get((repo_type, repo_id))
        user = self._user()
        if repo is None or (repo.private and user is None):
            self._error(404 if user else 401, "RepoNotFound", f"Repository Not Found for url: {self.path}", head)
            return None
        if write and user != repo_id.split("/")[0]:
            self._error(401 if user is None else 403, "", "Invalid credentials in Authorization header", head)
            return None
        return repo

    def _at(self, repo_type: str, repo_id: str, rev: str, write: bool, head: bool = False) -> tuple | None:
        """(repo, commit sha) of a revision, or None after answering with the error."""
        repo = self._repo(repo_type, repo_id, write, head)
        if repo is None:
            return None
        sha = repo.resolve(rev)
        if sha is None:
            self._error(404, "RevisionNotFound", f"Invalid rev id: {rev}", head)
            return None
        return repo, sha

    # ------------------------------------------------------------------ routes
    def do_HEAD(self) -> None:
        self._route("HEAD")

    def do_GET(self) -> None:
        self._route("GET")

    def do_POST(self) -> None:
        self._route("POST")

    def do_DELETE(self) -> None:
        self._route("DELETE")

    def _route(self, method: str) -> None:
        url = urlparse(self.path)
        path = url.path
        self.state.requests.append(f"{method} {path}")
        with self.state.lock:
            if method == "POST" and path == "/api/repos/create":
                return self._create_repo()
            if method == "POST" and path == "/api/validate-yaml":  # RepoCard.validate
                self._body()
                return self._send(200, {})
            if path == "/api/whoami-v2":
                user = self._user()
                if user is None:
                    return self._error(401, "", "Invalid user token.")
                return self._send(200, {"type": "user", "name": user, "auth": {"type": "access_token"}})
            m = re.fullmatch(r"/api/(model|dataset)s/([^/]+/[^/]+)/(revision|tree|preupload|commit|tag|branch)"
                             r"/([^/]+)(/.*)?", path)
            if m:
                repo_type, repo_id, action, rev, rest = m.groups()
                return getattr(self, f"_{action}")(repo_type, repo_id, unquote(rev), (rest or "").lstrip("/"),
                                                   parse_qs(url.query))
            m = re.fullmatch(r"/api/(model|dataset)s/([^/]+/[^/]+)/tag/([^/]+)", path)
            if m and method == "DELETE":
                return self._delete_tag(*m.groups())
            m = re.fullmatch(r"/api/(model|dataset)s/([^/]+/[^/]+)/refs", path)
            if m:
                return self._refs(*m.groups())
            m = re.fullmatch(r"/(datasets/)?([^/]+/[^/]+)/resolve/([^/]+)/(.+)", path)
            if m and method in ("GET", "HEAD"):
                prefix, repo_id, rev, file = m.groups()
                return self._resolve("dataset" if prefix else "model", repo_id, unquote(rev), unquote(file),
                                     head=method == "HEAD")
            self._error(404, "EntryNotFound", f"no route for {method} {path}")

    def _create_repo(self) -> None:
        user = self._user()
        if user is None:
            return self._error(401, "", "Invalid credentials in Authorization header")
        payload = json.loads(self._body() or b"{}")
        repo_type = payload.get("type") or "model"
        repo_id = f"{payload.get('organization') or user}/{payload['name']}"
        prefix = "datasets/" if repo_type == "dataset" else ""
        url = f"http://{self.headers['Host']}/{prefix}{repo_id}"
        if (repo_type, repo_id) in self.state.repos:
            return self._send(409, {"error": "You already created this repo", "url": url})
        if repo_id.split("/")[0] != user:
            return self._error(403, "", f"You don't have the rights to create {repo_id}")
        private = payload.get("private") or payload.get("visibility") == "private"
        repo = Repo(repo_id, repo_type, bool(private))
        sha = _sha(f"init {repo_id} {time.time_ns()}".encode())
        repo.commits[sha] = {".gitattributes": b""}
        repo.branches["main"] = sha
        self.state.repos[(repo_type, repo_id)] = repo
        self._send(200, {"url": url, "name": repo_id})

    def _revision(self, repo_type, repo_id, rev, rest, query) -> None:
        found = self._at(repo_type, repo_id, rev, write=False)
        if found is None:
            return
        repo, sha = found
        files = repo.commits[sha]
        self._send(200, {"id": repo_id, "_id": repo_id, "sha": sha, "private": repo.private,
                         "siblings": [{"rfilename": p, "size": len(b)} for p, b in sorted(files.items())],
                         "tags": [], "downloads": 0, "likes": 0})

    def _tree(self, repo_type, repo_id, rev, rest, query) -> None:
        found = self._at(repo_type, repo_id, rev, write=False)
        if found is None:
            return
        repo, sha = found
        recursive = query.get("recursive", ["false"])[0].lower() in ("1", "true")
        prefix = f"{rest.rstrip('/')}/" if rest else ""
        entries, folders = [], set()
        for p, b in sorted(repo.commits[sha].items()):
            if not p.startswith(prefix):
                continue
            tail = p[len(prefix):]
            if "/" in tail and not recursive:
                folders.add(prefix + tail.split("/")[0])
                continue
            if recursive:
                parts = tail.split("/")[:-1]
                folders.update(prefix + "/".join(parts[: i + 1]) for i in range(len(parts)))
            entries.append({"type": "file", "path": p, "size": len(b), "oid": _sha(b)})
        entries += [{"type": "directory", "path": f, "oid": _sha(f.encode())} for f in sorted(folders)]
        self._send(200, entries)

    def _refs(self, repo_type, repo_id) -> None:
        repo = self._repo(repo_type, repo_id, write=False)
        if repo is None:
            return
        self._send(200, {
            "branches": [{"name": n, "ref": f"refs/heads/{n}", "targetCommit": s} for n, s in repo.branches.items()],
            "tags": [{"name": n, "ref": f"refs/tags/{n}", "targetCommit": s} for n, s in repo.tags.items()],
            "converts": [], "pullRequests": []})

    def _preupload(self, repo_type, repo_id, rev, rest, query) -> None:
        if self._repo(repo_type, repo_id, write=True) is None:
            return
        files = json.loads(self._body())["files"]
        self._send(200, {"files": [{"path": f["path"], "uploadMode": "regular", "shouldIgnore": False}
                                   for f in files]})

    def _commit(self, repo_type, repo_id, rev, rest, query) -> None:
        body = self._body()
        repo = self._repo(repo_type, repo_id, write=True)
        if repo is None:
            return
        parent = repo.resolve(rev)
        if parent is None:
            return self._error(404, "RevisionNotFound", f"Invalid rev id: {rev}")
        files = dict(repo.commits[parent])
        summary = ""
        for line in body.decode().splitlines():
            if not line.strip():
                continue
            item = json.loads(line)
            key, value = item["key"], item["value"]
            if key == "header":
                summary = value.get("summary", "")
            elif key == "file":
                files[value["path"]] = base64.b64decode(value["content"])
            elif key == "deletedFile":
                files.pop(value["path"], None)
            elif key == "deletedFolder":
                files = {p: b for p, b in files.items() if not p.startswith(value["path"].rstrip("/") + "/")}
            else:
                return self._error(400, "", f"this test server takes regular files only, got {key!r}")
        sha = _sha(json.dumps(sorted((p, _sha(b)) for p, b in files.items())).encode() + parent.encode())
        repo.commits[sha] = files
        branch = rev if rev in repo.branches or rev == "main" else "main"
        repo.branches[branch] = sha
        prefix = "datasets/" if repo_type == "dataset" else ""
        self._send(200, {"commitUrl": f"http://{self.headers['Host']}/{prefix}{repo_id}/commit/{sha}",
                         "commitOid": sha, "commitMessage": summary, "success": True})

    def _tag(self, repo_type, repo_id, rev, rest, query) -> None:
        payload = json.loads(self._body() or b"{}")
        found = self._at(repo_type, repo_id, rev, write=True)
        if found is None:
            return
        repo, sha = found
        if payload["tag"] in repo.tags:
            return self._error(409, "", f"tag {payload['tag']} already exists")
        repo.tags[payload["tag"]] = sha
        self._send(200, {})

    def _delete_tag(self, repo_type, repo_id, tag) -> None:
        repo = self._repo(repo_type, repo_id, write=True)
        if repo is None:
            return
        if repo.tags.pop(unquote(tag), None) is None:
            return self._error(404, "RevisionNotFound", f"Invalid rev id: {tag}")
        self._send(200, {})

    def _branch(self, repo_type, repo_id, name, rest, query) -> None:
        payload = json.loads(self._body() or b"{}")
        repo = self._repo(repo_type, repo_id, write=True)
        if repo is None:
            return
        if name in repo.branches:
            return self._error(409, "", f"branch {name} already exists")
        repo.branches[name] = repo.resolve(payload.get("startingPoint") or "main")
        self._send(200, {})

    def _resolve(self, repo_type, repo_id, rev, file, head) -> None:
        found = self._at(repo_type, repo_id, rev, write=False, head=head)
        if found is None:
            return
        repo, sha = found
        files = repo.commits[sha]
        if file not in files:
            return self._error(404, "EntryNotFound", f"{file} does not exist at {rev}", head)
        data = files[file]
        self._send(200, data, {"X-Repo-Commit": sha, "ETag": f'"{_sha(data)}"',
                               "Content-Type": "application/octet-stream"}, head=head)


class LocalHub:
    """``with LocalHub(tokens) as hub:`` serves on ``hub.endpoint`` in a background thread."""

    def __init__(self, tokens: dict[str, str]):
        self.state = HubState(tokens)
        handler = type("BoundHandler", (Handler,), {"state": self.state})
        self.server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.endpoint = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> LocalHub:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.shutdown()
        self.server.server_close()
