// Runtime/BrowserWebSocket.cs, the WebGL player's stream, under Mono: compiled as a WebGL player
// (UNITY_WEBGL) and run with browser_stub.c LD_PRELOADed, the browser's side of the jslib, so the
// package's real [DllImport("__Internal")] calls and MonoPInvokeCallback callbacks run: strings
// out as UTF-8, text back through a pointer and a length (the stub overwrites and frees its
// buffer when the callback returns), socket ids, the close codes, the jslib's timeouts, cancel,
// dispose. Then, with a service's URL, a PlanSession plans over it against that live service:
// here the stand-in browser's sockets are System.Net.WebSockets, opened with the URL the C# side
// gave (no header: the key travels as ?api_key= as in a browser), every event delivered on the
// frame loop's thread as a browser's event loop would.
// Usage: mono browser.exe [http://127.0.0.1:PORT KEY]. Exit code 0 only if every check passes.
using System;
using System.Collections.Generic;
using System.Linq;
using System.Threading;
using System.Threading.Tasks;
using Exoserve;
using Newtonsoft.Json.Linq;

public static class BrowserStreamChecks
{
    static int failures, passes;

    static void Check(string name, bool ok, string why = "")
    {
        Console.WriteLine((ok ? "PASS " : "FAIL ") + name + (ok || why == "" ? "" : ": " + why));
        if (ok) passes++;
        else failures++;
    }

    static Exception Failure(Task t)
    {
        if (!t.IsCompleted) return null;
        if (t.IsCanceled) return new OperationCanceledException();
        return t.Exception == null ? null : t.Exception.InnerException;
    }

    const string Answer = "{\"id\":7,\"status\":\"ok\",\"message\":\"fine \u2713 \u00e9\",\"pressure_a\":[1.5,2,3,4],"
                          + "\"pressure_b\":[5,6,7,8.25]}";

    /// <summary>Open a stream through the stub: (stream, socket id).</summary>
    static Tuple<PlanStream, int> Open(ExoserveClient client)
    {
        var opening = client.OpenStreamAsync();
        var connect = Browser.Expect("connect");
        Browser.StubOpen(connect.Item2);
        return Tuple.Create(opening.Result, connect.Item2);
    }

    static void Scripted()
    {
        var client = new ExoserveClient("http://127.0.0.1:9", "k\u00e9y &=?", 0.5);

        // Open: the URL carries the key (escaped), the timeout is the client's; open on onOpen.
        var opening = client.OpenStreamAsync();
        var connect = Browser.Expect("connect");
        Check("connect asks the browser for ws://…/v1/plan/stream with the key as ?api_key=",
              connect.Item4 == "ws://127.0.0.1:9/v1/plan/stream?api_key=k%C3%A9y%20%26%3D%3F", connect.Item4);
        Check("the connect timeout is the client's (500 ms)", connect.Item3 == 500, connect.Item3.ToString());
        Check("not open before the browser says so", !opening.IsCompleted);
        Browser.StubOpen(connect.Item2);
        Check("open after onOpen", opening.IsCompleted && !opening.IsFaulted && opening.Result.IsOpen);
        Check("ExoserveWsInit once", Browser.StubInitCalls() == 1, Browser.StubInitCalls().ToString());
        var stream = opening.Result;
        int id = connect.Item2;
        Check("the stream's socket is the browser's", stream.Socket is BrowserWebSocket, stream.Socket.GetType().Name);

        // One exchange, UTF-8 both ways; the stub's buffer is overwritten after the callback.
        var raw = stream.SendRawAsync("{\"id\":\"\u00fc\u2713\"}");
        var send = Browser.Expect("send");
        Check("send: the text as UTF-8, on its socket, with the client's timeout",
              send.Item2 == id && send.Item3 == 500 && send.Item4 == "{\"id\":\"\u00fc\u2713\"}", send.Item4);
        Browser.Message(id, Answer);
        Check("the answer's text, copied within the callback",
              raw.IsCompleted && raw.Result == Answer, raw.IsCompleted ? raw.Result : "pending");

        var planned = stream.PlanJsonAsync("{}");
        Browser.Expect("send");
        Browser.Message(id, Answer);
        var a = planned.Result;
        Check("a StreamAnswer parsed from the callback's text",
              a.Status == PlanStatus.Ok && a.PressureB[3] == 8.25 && a.Message == "fine \u2713 \u00e9", a.Message);

        var refused = stream.PlanJsonAsync("{\"q\":[\"NaN\"]}");
        Browser.Expect("send");
        Browser.Message(id, "{\"id\":1,\"status_code\":422,\"error\":{\"detail\":\"q: finite numbers\",\"errors\":[]}}");
        var e = Failure(refused) as ExoserveException;
        Check("an error answer is ExoserveException(422, detail) and the stream stays open",
              e != null && e.StatusCode == 422 && e.Detail == "q: finite numbers" && stream.IsOpen);

        // The jslib's timer ran out (code -1): TimeoutException; the socket is gone.
        var late = stream.SendRawAsync("{}");
        Browser.Expect("send");
        Browser.Close(id, BrowserWebSocket.TimeoutCode, "no answer within 500 ms");
        Check("the jslib's timeout is a TimeoutException and the stream is closed",
              Failure(late) is TimeoutException && !stream.IsOpen, "" + Failure(late));
        var after = stream.SendRawAsync("{}");
        Check("no send after it: ExoserveException(0)",
              Failure(after) is ExoserveException && ((ExoserveException)Failure(after)).StatusCode == 0
              && Browser.Next() == null);
        Browser.Message(id, Answer);  // a late event for a forgotten id: ignored
        stream.Dispose();
        Check("a closed socket is not closed again", Browser.Next() == null);

        // Closed by the service while idle (a wrong key: 4401): reported by the next exchange.
        var s2 = Open(client);
        Browser.Close(s2.Item2, 4401, "missing or wrong API key");
        Check("a close while idle leaves IsOpen until it is read", s2.Item1.IsOpen);
        var keyed = s2.Item1.SendRawAsync("{}");
        var k = Failure(keyed) as ExoserveException;
        Check("then the next exchange fails at once with the close code 4401 and its reason",
              k != null && k.StatusCode == 4401 && k.Detail.Contains("wrong API key") && !s2.Item1.IsOpen
              && Browser.Next() == null, "" + k);
        s2.Item1.Dispose();

        // Closed during an exchange (the service stopping: 1012).
        var s3 = Open(client);
        var cut = s3.Item1.SendRawAsync("{}");
        Browser.Expect("send");
        Browser.Close(s3.Item2, 1012, "service restart");
        var c = Failure(cut) as ExoserveException;
        Check("a close during an exchange: ExoserveException(1012)", c != null && c.StatusCode == 1012, "" + c);
        s3.Item1.Dispose();

        // Nothing came back (1006 before open): status 0; the connect timer (-1): TimeoutException.
        var refusedOpen = client.OpenStreamAsync();
        Browser.Close(Browser.Expect("connect").Item2, 1006, "");
        var r = Failure(refusedOpen) as ExoserveException;
        Check("refused before open: ExoserveException(0)", r != null && r.StatusCode == 0, "" + Failure(refusedOpen));
        var slowOpen = client.OpenStreamAsync();
        Browser.Close(Browser.Expect("connect").Item2, BrowserWebSocket.TimeoutCode, "not open within 500 ms");
        Check("not open in time: TimeoutException", Failure(slowOpen) is TimeoutException, "" + Failure(slowOpen));

        // Cancelled: OperationCanceledException, and the browser's socket is closed (1000).
        var s4 = Open(client);
        var cancel = new CancellationTokenSource();
        var cancelled = s4.Item1.SendRawAsync("{}", cancel.Token);
        Browser.Expect("send");
        cancel.Cancel();
        var closed = Browser.Next();
        Check("cancel: OperationCanceledException and a close 1000 of that socket",
              Failure(cancelled) is OperationCanceledException && closed != null && closed.Item1 == "close"
              && closed.Item2 == s4.Item2 && closed.Item3 == 1000 && !s4.Item1.IsOpen);
        s4.Item1.Dispose();

        // Two streams at once: each answer reaches its own.
        var s5 = Open(client);
        var s6 = Open(client);
        var x5 = s5.Item1.SendRawAsync("five");
        var x6 = s6.Item1.SendRawAsync("six");
        Browser.Expect("send");
        Browser.Expect("send");
        Browser.Message(s6.Item2, "for six");
        Browser.Message(s5.Item2, "for five");
        Check("answers go to their own socket", x5.Result == "for five" && x6.Result == "for six");
        s5.Item1.Dispose();
        var d = Browser.Next();
        Check("Dispose closes with 1000", d != null && d.Item1 == "close" && d.Item2 == s5.Item2 && d.Item3 == 1000);
        s6.Item1.Dispose();
        Browser.Next();
        Check("no socket left for the browser to call back, no buffer left",
              BrowserWebSocket.LiveCount == 0 && Browser.StubLiveBuffers() == 0,
              BrowserWebSocket.LiveCount + " " + Browser.StubLiveBuffers());
        client.Dispose();
    }

    static void Live(string url, string key)
    {
        var watch = System.Diagnostics.Stopwatch.StartNew();
        Func<double> now = () => watch.Elapsed.TotalSeconds;
        var bridge = new Bridge();
        var client = new ExoserveClient(url, key, 2.0);
        var session = new PlanSession(client, null, null, now);
        var request = new StreamRequest
        {
            Frame = Frame.Unity,
            Q = new[] { 0.7, 0.26, 0.78, 0.17 },
            Target = new BandTarget { Anchor = new[] { 0.25, -0.75, 0.35 }, Stiffness = 90 },
            Objective = Objective.Smooth,
        };
        int withoutT = 0, seen = 0, planFrames = 0;
        string lastSent = null;
        var statuses = new HashSet<string>();
        while (now() < 90 && (session.Answered < 40 || planFrames < 20))
        {
            bridge.Pump();
            request.Q[0] = 0.7 + 0.2 * Math.Sin(now());
            session.Tick(request);
            if (session.LastSentJson != null && session.LastSentJson != lastSent)
            {
                lastSent = session.LastSentJson;
                seen++;
                if (JObject.Parse(lastSent)["t"] == null) withoutT++;
            }
            if (session.LastAnswer != null) statuses.Add(session.LastAnswer.Status.ToString());
            if (session.Command == CommandKind.Plan && session.State == ConnectionState.Connected) planFrames++;
            Thread.Sleep(11);  // about 90 frames a second
        }
        Check("a PlanSession over the browser's WebSocket got 40 answers from the live service",
              session.Answered >= 40 && session.UsesStream, "answered " + session.Answered + ", error " + session.LastError);
        Check("and commanded fresh plans (Connected, Plan) for 20 frames", planFrames >= 20, planFrames.ToString());
        Check("every message went through the jslib's send with `t`", seen > 0 && withoutT == 0 && bridge.Sent.Count >= 40,
              seen + " seen, " + withoutT + " without t");
        Check("the key travelled as ?api_key= (no header: the service accepted the URL's)",
              bridge.Urls.Count >= 1 && bridge.Urls.All(u => u.Contains("/v1/plan/stream?api_key=")), string.Join(" ", bridge.Urls));
        Check("MaxRate came from the live service's /v1/model", session.MaxRateFromService && session.MaxRate > 0);
        Console.WriteLine("INFO answered " + session.Answered + " statuses " + string.Join(",", statuses)
                          + " connections " + session.Connections);
        session.Dispose();
        bridge.Pump();
        client.Dispose();
    }

    public static int Main(string[] args)
    {
        try
        {
            Scripted();
            if (args.Length >= 1) Live(args[0], args.Length >= 2 ? args[1] : null);
        }
        catch (Exception e)
        {
            Check("no exception", false, e.ToString());
        }
        Console.WriteLine((failures == 0 ? "ALL PASSED " : "FAILED ") + passes + " passed, " + failures + " failed");
        return failures == 0 ? 0 : 1;
    }
}
