// IHttpTransport over UnityWebRequest: every Unity platform, WebGL included (there the browser's
// fetch does the request, so the service needs --cors-origins for the page's origin).
#if UNITY_5_3_OR_NEWER
using System;
using System.Collections.Generic;
using System.Diagnostics;
using System.Text;
using System.Threading;
using System.Threading.Tasks;
using UnityEngine.Networking;

namespace Exoserve
{
    /// <summary>Call SendAsync from Unity's main thread, as UnityWebRequest requires (every
    /// ExoserveClient method starts its request before its first await, so calling the client
    /// from a MonoBehaviour is enough).
    /// <para>Timeouts: UnityWebRequest.timeout (whole seconds, rounded up) ends every request.
    /// Outside WebGL a timer also completes the returned task at the exact timeout (and at a
    /// cancellation) even if Unity's request is still running; that request is then aborted on
    /// the main thread and disposed when it ends. A WebGL player has no threads, so timers never
    /// fire there: the request's own timeout is the only one, and continuations run on the main
    /// thread, inside Unity's completed callback.</para>
    /// <para>Unity 2022.1 and newer refuse plain http:// by default ("Insecure connection not
    /// allowed"); the error then says which Player setting allows it.</para></summary>
    public sealed class UnityWebRequestTransport : IHttpTransport
    {
        public Task<HttpAnswer> SendAsync(string method, string url, string jsonBody,
                                          IDictionary<string, string> headers, TimeSpan timeout,
                                          CancellationToken cancel)
        {
#if UNITY_WEBGL && !UNITY_EDITOR
            // One thread: the continuations run inline, on the main thread.
            var done = new TaskCompletionSource<HttpAnswer>();
#else
            // Continuations (reading the JSON: 1.9 MB for a full 1000-point trajectory) run on the
            // thread pool, not inside Unity's completed callback on the main thread.
            var done = new TaskCompletionSource<HttpAnswer>(TaskCreationOptions.RunContinuationsAsynchronously);
#endif
            if (cancel.IsCancellationRequested)
            {
                done.SetCanceled();
                return done.Task;
            }
            var request = new UnityWebRequest(url, method);
            if (jsonBody != null)
            {
                request.uploadHandler = new UploadHandlerRaw(Encoding.UTF8.GetBytes(jsonBody));
                request.SetRequestHeader("Content-Type", "application/json");
            }
            request.downloadHandler = new DownloadHandlerBuffer();
            if (headers != null)
                foreach (var h in headers) request.SetRequestHeader(h.Key, h.Value);
            int seconds = Math.Max(1, (int)Math.Ceiling(timeout.TotalSeconds));
            request.timeout = seconds;
            var watch = Stopwatch.StartNew();
            var main = SynchronizationContext.Current;  // Unity's main thread
            Action<bool> giveUp = cancelled =>
            {
                bool first = cancelled ? done.TrySetCanceled()
                                       : done.TrySetException(new TimeoutException(
                                             method + " " + url + ": no answer within " + timeout.TotalSeconds + " s"));
                if (!first) return;
                SendOrPostCallback abort = _ =>
                {
                    try { request.Abort(); } catch (Exception) { }  // already finished or disposed
                };
                if (main != null) main.Post(abort, null);
                else abort(null);
            };
            var onCancel = cancel.Register(() => giveUp(true));
#if UNITY_WEBGL && !UNITY_EDITOR
            Action release = () => onCancel.Dispose();
#else
            var timer = new CancellationTokenSource(timeout);
            var onTimer = timer.Token.Register(() => giveUp(false));
            Action release = () =>
            {
                onCancel.Dispose();
                onTimer.Dispose();
                timer.Dispose();
            };
#endif
            UnityWebRequestAsyncOperation operation;
            try
            {
                operation = request.SendWebRequest();
            }
            catch (InvalidOperationException e)  // Unity 2022.1+: "Insecure connection not allowed"
            {
                release();
                request.Dispose();
                done.TrySetException(new ExoserveException(0, method + " " + url + ": " + TransportErrors.Explain(e.Message)));
                return done.Task;
            }
            Action<UnityEngine.AsyncOperation> finished = _ =>
            {
                release();
                try
                {
                    if (request.result == UnityWebRequest.Result.ConnectionError)
                    {
                        var error = request.error ?? "";
                        if (error.IndexOf("timeout", StringComparison.OrdinalIgnoreCase) >= 0
                            || error.IndexOf("timed out", StringComparison.OrdinalIgnoreCase) >= 0
                            || watch.Elapsed.TotalSeconds >= seconds)
                            done.TrySetException(new TimeoutException(
                                method + " " + url + ": no answer within " + seconds + " s (UnityWebRequest.timeout)"));
                        else
                            done.TrySetException(new ExoserveException(0, method + " " + url + ": " + TransportErrors.Explain(error)));
                    }
                    else
                        done.TrySetResult(new HttpAnswer((int)request.responseCode,
                                                         request.downloadHandler.text ?? ""));
                }
                finally { request.Dispose(); }
            };
            if (operation.isDone) finished(operation);
            else operation.completed += finished;
            return done.Task;
        }

        public void Dispose() { }
    }
}
#endif
