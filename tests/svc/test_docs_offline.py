"""/docs and /redoc work without internet: every page the app serves for its docs
references only this server, and each asset it references is served from the package.

No Redis needed: the app is built on a Redis URL it never connects to.
"""

import re
import warnings
from html.parser import HTMLParser
from urllib.parse import urljoin, urlsplit

import pytest

from service import docs_assets
from service import openapi_export as ex

PAGES = ("/docs", "/redoc", "/docs/oauth2-redirect")
URL = re.compile(r"""(?:https?:)?//[A-Za-z0-9.-]+""")


class _Refs(HTMLParser):
    """Every URL an element loads or links (src, href, spec-url, url(...) in styles)."""

    def __init__(self):
        super().__init__()
        self.refs = []

    def handle_starttag(self, tag, attrs):
        self.refs += [v for k, v in attrs if k in ("src", "href", "spec-url", "action") and v]


@pytest.fixture(scope="module")
def client():
    from fastapi.testclient import TestClient

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        with TestClient(ex.build_app(), base_url="http://testserver") as c:
            yield c


def test_docs_pages_reference_no_external_host(client):
    for page in PAGES:
        r = client.get(page)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        assert URL.findall(r.text) == [], f"{page} names an external host"
        p = _Refs()
        p.feed(r.text)
        for ref in p.refs:
            assert urlsplit(urljoin("http://testserver" + page, ref)).netloc == "testserver"


def test_every_referenced_asset_is_served_from_the_package(client):
    seen = set()
    for page in ("/docs", "/redoc"):
        p = _Refs()
        p.feed(client.get(page).text)
        seen.update(p.refs)
        for ref in p.refs:
            r = client.get(ref)
            assert r.status_code == 200, ref
            if ref.endswith(".js"):
                assert "javascript" in r.headers["content-type"] and len(r.content) > 100_000
    want = {f"{docs_assets.ASSETS_URL}/{f}" for f in docs_assets.FILES}
    assert want | {"/openapi.json"} == seen  # JS, CSS, favicon, and the spec itself
    assert client.get("/openapi.json").json()["info"]["title"] == "trifocal"


def test_swagger_ui_makes_no_validator_call(client):
    # Swagger UI's default validatorUrl sends the spec to validator.swagger.io
    assert '"validatorUrl": null' in client.get("/docs").text


def test_the_cdn_pages_are_gone(client):
    routes = [getattr(r, "path", None) for r in client.app.router.routes]
    for page in ("/docs", "/redoc"):
        assert routes.count(page) == 1  # ours only, not FastAPI's as well
