// The lease's heartbeat clock, in a worker: a browser throttles the timers of a tab in the
// background to one a second or less, and a 0.5 s dead-man would latch while the operator looks at
// another tab. A dedicated worker's timers are not throttled so. It only ticks; the page sends.
'use strict';
let timer = null;
onmessage = (e) => {
  if (timer) clearInterval(timer);
  timer = e.data > 0 ? setInterval(() => postMessage('beat'), e.data) : null;
};
