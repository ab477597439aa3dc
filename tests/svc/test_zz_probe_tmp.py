import sys
sys.path.insert(0, "/work/main")
from tests.svc import test_bad_input as t
def test_show(client, settings, redis):
    ids = {n: client.post("/v1/jobs", json=p).json()["id"] for n, p in t._degenerate_payloads().items()}
    t.burst(settings, redis)
    for n, i in ids.items():
        j = client.get(f"/v1/jobs/{i}").json()
        r = j["result"] or {}
        print("\nOUT", n, j["status"], j["error"], r.get("status"), r.get("n_solutions"), r.get("warnings"), r.get("stats", {}).get("method"), r.get("stats", {}).get("seconds"),
              sorted({w for s in r.get("solutions", []) for w in s["warnings"]})[:3])
